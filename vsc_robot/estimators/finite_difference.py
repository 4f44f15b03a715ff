"""Backward difference of the measured position, then a first-order low-pass: what practitioners use.

Per joint, at control period h and cutoff frequency f_c,

    v_raw_k = (q_meas_k - q_meas_{k-1}) / h
    v_k     = v_{k-1} + a (v_raw_k - v_{k-1}),     a = 1 - exp(-2 pi f_c h)
    e1_hat  = q_meas_k - theta_d_k,   e2_hat = v_k - theta_d'_k

The filter is the exact zero-order-hold discretization of v' = 2 pi f_c (v_raw - v). The
difference amplifies measurement noise like 1/h (white noise sigma gives sqrt(2) sigma / h before
the filter), and the filter trades that against a lag of about 1 / (2 pi f_c). No model is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from vsc_robot.layout import rows
from vsc_robot.parts import param

ROWS = rows("FiniteDifferenceRows", "q_prev", "qd_filtered", "e2_hat0", "gain", "inv_h")
SIGNALS: tuple[str, ...] = ()


@dataclass(frozen=True)
class FiniteDifferenceParams:
    """Parameters of the filtered backward difference.

    Attributes:
        cutoff_hz: Low-pass cutoff f_c, Hz (> 0).
    """

    cutoff_hz: float = 30.0


def prepare(params: FiniteDifferenceParams, n: int, h: float) -> tuple[np.ndarray, np.ndarray]:
    """State rows (the filter gain a and 1/h in their rows) and an unused (1, 1) matrix."""
    st = np.zeros((len(ROWS), n))
    st[ROWS.gain] = 1.0 - math.exp(-2.0 * math.pi * params.cutoff_hz * h)
    st[ROWS.inv_h] = 1.0 / h
    return st, np.zeros((1, 1))


def reset(st: np.ndarray, mat: np.ndarray, e1_hat0: np.ndarray, e2_hat0: np.ndarray) -> None:
    """The filter starts at the initial velocity estimate; e1_hat0 is unused (the position is measured)."""
    st[ROWS.q_prev] = 0.0
    st[ROWS.qd_filtered] = 0.0
    st[ROWS.e2_hat0] = e2_hat0


@numba.njit(cache=True, nogil=True, inline="always")
def update(k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
    """One sample (see module docstring); k == 0 starts the filter at theta_d'_0 + e2_hat0."""
    n = st.shape[1]
    for i in range(n):
        if k == 0:
            st[ROWS.qd_filtered, i] = theta_d_dot[i] + st[ROWS.e2_hat0, i]
        else:
            v_raw = (q_meas[i] - st[ROWS.q_prev, i]) * st[ROWS.inv_h, i]
            st[ROWS.qd_filtered, i] += st[ROWS.gain, i] * (v_raw - st[ROWS.qd_filtered, i])
        st[ROWS.q_prev, i] = q_meas[i]
        e1_hat[i] = q_meas[i] - theta_d[i]
        e2_hat[i] = st[ROWS.qd_filtered, i] - theta_d_dot[i]


# --------------------------------------------------------------------------- configuration and properties


@dataclass(frozen=True)
class Config:
    """The ``[estimator.finite_difference]`` table.

    Attributes:
        cutoff_hz: Low-pass cutoff f_c, Hz (>= 0); 0 = the rule f_c = 1 / (2 pi eps), the high-gain
            observer's bandwidth (eps = ``estimator.eps``).
    """

    cutoff_hz: float = param(0.0, unit="Hz", allowed=">= 0 Hz (0 = the rule 1/(2 pi eps))", ok=lambda x: x >= 0)


def from_config(config: Config, s, nominal, path, rules) -> FiniteDifferenceParams:
    """The parameters to run with: the given cutoff, else the rule (:class:`Config`)."""
    return FiniteDifferenceParams(cutoff_hz=config.cutoff_hz or 1.0 / (2.0 * math.pi * s.estimator.eps))


def lag(s) -> float:
    """The low-frequency lag of the velocity estimate, s: about 2 eps (the filter's 1 / (2 pi f_c) at the rule,
    plus half a difference step), the value the designs' loop delay uses for every estimator but the high-gain ones."""
    return 2.0 * s.estimator.eps


def tuned_fields(params: FiniteDifferenceParams, n: int) -> dict:
    """The table fields that pin ``params`` (the benchmark's frozen protocol)."""
    return {"estimator.finite_difference.cutoff_hz": float(params.cutoff_hz)}


def at_bandwidth(w: float, frozen: dict, s) -> dict:
    """The principal parameter at bandwidth ``w`` rad/s (the benchmark's tuned protocol): f_c = w / (2 pi)."""
    return {"estimator.finite_difference.cutoff_hz": w / (2.0 * math.pi)}
