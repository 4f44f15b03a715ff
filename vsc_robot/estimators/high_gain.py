"""The thesis' high-gain observer (4.3)-(4.4), per joint, in error coordinates.

With e1 = q_meas - theta_d from the measurement and d the model input held over the period,

    e1_hat' = e2_hat + (alpha1 / eps) (e1 - e1_hat)
    e2_hat' = d      + (alpha2 / eps^2) (e1 - e1_hat),   d = -theta_d'' + F0(p) + G0(p) tau

(F0, G0: the nominal drift and input gain at the law's evaluation point p; the loop passes
``d_model``, which the law computes with the torque it applied). The gain 1/eps makes the
estimation error decay like exp(-t / eps) after an initial peak of order 1/eps (peaking).

Discretization (:func:`vsc_robot.observer.discretize`): over one control period h the measured e1 is
interpolated linearly between samples (first-order hold), d is held (zero-order hold, as tau is),
and the linear part is integrated exactly with a matrix exponential. The discrete observer keeps
the continuous poles exp(-h lambda / eps): stable and accurate for any h / eps (tested to 0.2),
unlike forward Euler, which is unstable for h / eps > ~1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from vsc_robot.layout import rows
from vsc_robot.observer import discretize, stacked_update_matrix

# Rows 0-4 are the stacked input z of the update [e1_hat; e2_hat]+ = K z (the order K expects).
ROWS = rows("HighGainRows", "e1_hat", "e2_hat", "e1_prev", "d_prev", "e1_now", "next_e1_hat", "next_e2_hat")
SIGNALS: tuple[str, ...] = ()
#: Rows of z, in K's column-block order.
_N_Z = 5


@dataclass(frozen=True)
class HighGainParams:
    """Parameters of the high-gain observer.

    Attributes:
        eps: epsilon, s (> 0); the gains are alpha1 / eps and alpha2 / eps^2.
        alpha1: alpha1 (> 0).
        alpha2: alpha2 (> 0); s^2 + alpha1 s + alpha2 has real roots when alpha2 <= alpha1^2 / 4.
        model_input: True (the thesis): the model input d drives e2_hat'; False: d = 0.
    """

    eps: float = 0.005
    alpha1: float = 2.0
    alpha2: float = 1.0
    model_input: bool = True


def prepare(params: HighGainParams, n: int, h: float) -> tuple[np.ndarray, np.ndarray]:
    """State rows and the update matrix K, shape (2n, 5n), for n joints at control period h.

    ``model_input = False`` zeroes K's d_prev column block: the same observer with d = 0 in (4.4)
    (the thesis' proof needs d; in a sampled loop it also carries the model's mismatch and the
    law's switching into the estimate, which the benchmark's rows without it measure).
    """
    st = np.zeros((len(ROWS), n))
    mat = stacked_update_matrix(discretize(params.eps, params.alpha1, params.alpha2, h), n)
    if not params.model_input:
        mat[:, ROWS.d_prev * n:(ROWS.d_prev + 1) * n] = 0.0
    joint_of_row, joint_of_col = np.arange(2 * n) % n, np.arange(_N_Z * n) % n
    if np.any(mat[joint_of_row[:, None] != joint_of_col[None, :]] != 0.0):
        raise AssertionError("high_gain: K couples joints; update() reads only its block diagonal")
    return st, mat


def reset(st: np.ndarray, mat: np.ndarray, e1_hat0: np.ndarray, e2_hat0: np.ndarray) -> None:
    """Initial estimate, shape (n,) each (rad, rad/s)."""
    st[:] = 0.0
    st[ROWS.e1_hat] = e1_hat0
    st[ROWS.e2_hat] = e2_hat0


@numba.njit(cache=True, nogil=True, inline="always")
def update(k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
    """One sample: [e1_hat; e2_hat]+ = K [e1_hat; e2_hat; e1_prev; d_prev; e1_now] (see module docstring)."""
    n = st.shape[1]
    for i in range(n):
        st[ROWS.e1_now, i] = q_meas[i] - theta_d[i]
        st[ROWS.d_prev, i] = d_model[i]
    if k > 0:
        # K is block-diagonal (the joints' observers are independent; prepare checks it): only joint i's column
        # of each block can be nonzero. The sum keeps K @ z's order over the nonzero terms and starts at +0, so
        # it is the dense product bit for bit (a zero term never changes a sum that starts at +0; finite z).
        for i in range(n):
            acc1 = 0.0
            acc2 = 0.0
            for row in range(_N_Z):
                z = st[row, i]
                acc1 += mat[i, row * n + i] * z
                acc2 += mat[n + i, row * n + i] * z
            st[ROWS.next_e1_hat, i] = acc1
            st[ROWS.next_e2_hat, i] = acc2
        for i in range(n):
            st[ROWS.e1_hat, i] = st[ROWS.next_e1_hat, i]
            st[ROWS.e2_hat, i] = st[ROWS.next_e2_hat, i]
    for i in range(n):
        st[ROWS.e1_prev, i] = st[ROWS.e1_now, i]
        e1_hat[i] = st[ROWS.e1_hat, i]
        e2_hat[i] = st[ROWS.e2_hat, i]


# --------------------------------------------------------------------------- configuration and properties


@dataclass(frozen=True)
class Config:
    """The ``[estimator.high_gain]`` table: empty. The observer's eps, alpha1, alpha2 and model_input are
    ``[estimator]``'s own fields (the thesis' observer defines them; other kinds' rules and the designs read them)."""


def from_config(config: Config, s, nominal, path, rules) -> HighGainParams:
    """The observer of ``[estimator]``'s eps, alpha1, alpha2, model_input."""
    e = s.estimator
    if e.model_input:  # the thesis' observer, built exactly as before the option existed
        return HighGainParams(eps=e.eps, alpha1=e.alpha1, alpha2=e.alpha2)
    return HighGainParams(eps=e.eps, alpha1=e.alpha1, alpha2=e.alpha2, model_input=False)


def lag(s) -> float:
    """The low-frequency lag of the velocity estimate, s: alpha1 eps / alpha2 (the transfer from e2 to e2_hat is
    alpha2 / (eps^2 p^2 + alpha1 eps p + alpha2))."""
    e = s.estimator
    return e.alpha1 * e.eps / e.alpha2


def peaking_time(s) -> float:
    """When the observer's peaking has decayed, s: 10 eps ln(1 / eps) (eps capped at 0.5 s in the log); the
    "late" estimation-error metric starts there. Only an estimator that peaks in eps defines this (the advisor
    sweeps eps of such an estimator)."""
    eps = s.estimator.eps
    return 10 * eps * math.log(1 / min(eps, 0.5))


#: How :func:`peaking_time` is written in the printed summaries.
PEAKING_RULE = "10 eps ln 1/eps"


def run_label(s) -> str:
    """What the run summary's head line adds for this estimator."""
    return f", eps={s.estimator.eps:g} s"


def metrics_fields(s) -> dict:
    """Identification fields the run's metrics carry for this estimator."""
    return {"eps": s.estimator.eps}


def tuned_fields(params: HighGainParams, n: int) -> dict:
    """No field is set by a rule (eps is the scenario's)."""
    return {}


def at_bandwidth(w: float, frozen: dict, s) -> dict:
    """The principal parameter at bandwidth ``w`` rad/s: eps = sqrt(alpha2) / w (the poles' geometric mean)."""
    return {"estimator.eps": math.sqrt(s.estimator.alpha2) / w}


#: The shared ``[estimator]`` fields this kind reads (its parameters as the benchmark's tables show them).
SHARED_FIELDS = ("eps", "model_input")
