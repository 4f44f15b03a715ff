"""NOT REALIZABLE ON A ROBOT: the plant's true velocity, the ideal sensor to compare estimators with.

It is not an upper bound on accuracy: with a discontinuous law a filtered estimate can track better
(``docs/benchmark.md``).

    e1_hat = q_meas - theta_d,    e2_hat = qdot_true - theta_d'

This is the only part of vsc-robot that reads the simulator's state: the loop passes it the
plant's joint velocities (MuJoCo ``qvel``) because the composition says ``reads_true_state``, and
every run that uses it says so in its metrics (``reads_true_state: true``), its summary row and its
recording. A law's error with ``true_velocity`` bounds what any velocity estimator can give it
(state-feedback performance, which the thesis' observer recovers as eps -> 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from vsc_robot.layout import rows

ROWS = rows("TrueVelocityRows", "unused")
SIGNALS: tuple[str, ...] = ()
#: Read by the loop and the labels: this estimator needs the plant's true velocity.
READS_TRUE_STATE = True


@dataclass(frozen=True)
class TrueVelocityParams:
    """No parameters: the velocity is read from the plant."""


def prepare(params: TrueVelocityParams, n: int, h: float) -> tuple[np.ndarray, np.ndarray]:
    """An unused state row and (1, 1) matrix (the kernel signature is shared)."""
    return np.zeros((len(ROWS), n)), np.zeros((1, 1))


def reset(st: np.ndarray, mat: np.ndarray, e1_hat0: np.ndarray, e2_hat0: np.ndarray) -> None:
    """Nothing to reset: the initial estimate is the true state."""


@numba.njit(cache=True, nogil=True, inline="always")
def update(k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
    """e1_hat from the measurement, e2_hat from the plant's TRUE velocity ``qd_true`` (shape (n,)); d_model unused.

    The one kernel that reads ``qd_true`` (every estimator receives it; the loop hands zeros to the others, and
    :func:`vsc_robot.parts.check_registry` refuses a kernel that reads it without ``READS_TRUE_STATE``).
    """
    for i in range(q_meas.shape[0]):
        e1_hat[i] = q_meas[i] - theta_d[i]
        e2_hat[i] = qd_true[i] - theta_d_dot[i]


# --------------------------------------------------------------------------- configuration and properties

#: The estimator has no configuration table (it has no parameters).
Config = None


def from_config(config, s, nominal, path, rules) -> TrueVelocityParams:
    """No parameters."""
    return TrueVelocityParams()


def lag(s) -> float:
    """No lag: the velocity is the plant's."""
    return 0.0
