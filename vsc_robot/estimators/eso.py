"""Linear extended state observer (Gao's bandwidth parametrization), exact discretization.

Per joint i, in error coordinates, the arm is written ė1 = e2, ė2 = d_model + x3, where
d_model = -theta_d'' + H0^-1 (tau - C0 v - g0) is the nominal model's prediction (given by the
loop, held over the period like tau) and x3 the lumped uncertainty (payload, estimation error of
the evaluation point, friction...), taken as an extra state with x3' = 0. The observer (Gao,
"Scaling and bandwidth-parameterization based controller tuning", ACC 2003) is

    x1' = x2 + beta1 (e1 - x1)
    x2' = x3 + d_model + beta2 (e1 - x1)
    x3' =      beta3 (e1 - x1),       beta = (3 w0, 3 w0^2, w0^3),

so that its error dynamics have the characteristic polynomial (s + w0)^3: all poles at -w0
(w0 the observer bandwidth, rad/s). From the measurement e1 to the estimates:

    x1/e1 = (3 w0 s^2 + 3 w0^2 s + w0^3) / (s + w0)^3,   x2/e1 = s (3 w0^2 s + w0^3) / (s + w0)^3,

so the velocity error with d_model = 0 is (x2 - s e1)/e1 = -s^3 (s + 3 w0) / (s + w0)^3 (zero
for a constant e1'', the role of the extended state).

Discretization (as vsc_robot/observer.py does for the high-gain observer): over one period h the
measurement e1 is interpolated linearly between samples (first-order hold: the estimate at t_k
uses e1_{k-1} and e1_k, and the position the arm passes between samples is a smooth curve) and
d_model is held (zero-order hold, as tau is). The linear system is then integrated exactly with
one matrix exponential, so the discrete poles are exp(-w0 h) for any h (stable and accurate at
coarse sampling, unlike forward Euler, whose poles 1 - w0 h leave the unit circle for w0 h > 2):

    x_k = Phi x_{k-1} + (G0 - G1) e1_{k-1} + G1 e1_k + Gd d_model_{k-1}.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy.linalg import expm

from vsc_robot.layout import rows
from vsc_robot.parts import param

ROWS = rows("EsoRows", "x1", "x2", "x3", "e1_prev")
SIGNALS: tuple[str, ...] = ("x3",)  # lumped-uncertainty estimate, rad/s^2
# mat columns: Phi (3), then the responses to e1_{k-1}, e1_k and d_model_{k-1}.
_PHI, _G_PREV, _G_NEW, _G_D = 0, 3, 4, 5


@dataclass(frozen=True)
class EsoParams:
    """Parameters of the observer.

    Attributes:
        bandwidth: w0, rad/s (> 0): all observer poles at -w0; gains 3 w0, 3 w0^2, w0^3.
    """

    bandwidth: float

    def __post_init__(self):
        if not (math.isfinite(self.bandwidth) and self.bandwidth > 0):
            raise ValueError(f"eso.bandwidth: must be > 0 rad/s (got {self.bandwidth!r})")


def gains(bandwidth: float) -> np.ndarray:
    """(beta1, beta2, beta3) = (3 w0, 3 w0^2, w0^3), units 1/s, 1/s^2, 1/s^3."""
    w = float(bandwidth)
    return np.array([3.0 * w, 3.0 * w * w, w ** 3])


def continuous_matrices(bandwidth: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of x' = A x + B [e1, d_model], shapes (3, 3) and (3, 2)."""
    b1, b2, b3 = gains(bandwidth)
    a = np.array([[-b1, 1.0, 0.0], [-b2, 0.0, 1.0], [-b3, 0.0, 0.0]])
    b = np.array([[b1, 0.0], [b2, 1.0], [b3, 0.0]])
    return a, b


def discretize(bandwidth: float, h: float) -> np.ndarray:
    """Exact FOH (e1) / ZOH (d_model) discretization; returns mat, shape (3, 6) (column layout above)."""
    if not h > 0:
        raise ValueError(f"control period must be > 0 s (got {h!r})")
    a, b = continuous_matrices(bandwidth)
    # Augmented state [x, u, w]: x' = A x + B u, u' = w / h, w' = 0 (u: inputs at t_{k-1}, w: their change).
    z = np.zeros((7, 7))
    z[:3, :3] = a * h
    z[:3, 3:5] = b * h
    z[3:5, 5:7] = np.eye(2)
    ez = expm(z)
    phi, gam0, gam1 = ez[:3, :3], ez[:3, 3:5], ez[:3, 5:7]
    mat = np.empty((3, 6))
    mat[:, _PHI:_PHI + 3] = phi
    mat[:, _G_PREV] = gam0[:, 0] - gam1[:, 0]
    mat[:, _G_NEW] = gam1[:, 0]
    mat[:, _G_D] = gam0[:, 1]
    return mat


def prepare(params: EsoParams, n: int, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(st, mat) for n joints at control period h (s); mat holds the discrete coefficients."""
    return np.zeros((len(ROWS), n)), discretize(params.bandwidth, h)


def reset(st: np.ndarray, mat: np.ndarray, e1_hat0: np.ndarray, e2_hat0: np.ndarray) -> None:
    """Initial estimate x = (e1_hat0, e2_hat0, 0), shape (n,) each (rad, rad/s)."""
    st[ROWS.x1] = e1_hat0
    st[ROWS.x2] = e2_hat0
    st[ROWS.x3] = 0.0
    st[ROWS.e1_prev] = 0.0


@numba.njit(cache=True, nogil=True, inline="always")
def update(k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
    """One sample: x_k = Phi x_{k-1} + (G0 - G1) e1_{k-1} + G1 e1_k + Gd d_model_{k-1}.

    Args:
        k: Step index; k == 0 records e1_0 and outputs the reset estimate.
        st: State, shape (len(ROWS), n).
        mat: Coefficients from :func:`discretize`, shape (3, 6).
        q_meas, theta_d, theta_d_dot, d_model: Shape (n,) (rad, rad, rad/s, rad/s^2); d_model is
            the previous step's model prediction, held over the period.
        e1_hat, e2_hat: Outputs, shape (n,), rad and rad/s.
    """
    n = q_meas.shape[0]
    for i in range(n):
        e1 = q_meas[i] - theta_d[i]
        if k > 0:
            x1 = st[ROWS.x1, i]
            x2 = st[ROWS.x2, i]
            x3 = st[ROWS.x3, i]
            ep = st[ROWS.e1_prev, i]
            d = d_model[i]
            for r in range(3):
                st[ROWS.x1 + r, i] = (mat[r, 0] * x1 + mat[r, 1] * x2 + mat[r, 2] * x3 + mat[r, 3] * ep
                                      + mat[r, 4] * e1 + mat[r, 5] * d)
        st[ROWS.e1_prev, i] = e1
        e1_hat[i] = st[ROWS.x1, i]
        e2_hat[i] = st[ROWS.x2, i]


def tune(eps: float, alpha1: float = 2.0, alpha2: float = 1.0) -> EsoParams:
    """The tuning rule: w0 = sqrt(alpha2) / eps, the high-gain observer's pole scale.

    The high-gain observer's error poles are the roots of s^2 + (alpha1/eps) s + alpha2/eps^2;
    their geometric mean is sqrt(alpha2)/eps (both poles at -1/eps for the thesis' alpha = (2, 1)).
    Putting the ESO's three poles there gives both observers the same speed, so a comparison
    shows the effect of the structure (the extended state), not of a faster observer.

    Args:
        eps: The high-gain observer's epsilon, s (> 0).
        alpha1: Its alpha1 (> 0; not used by the rule, checked only).
        alpha2: Its alpha2 (> 0).

    Returns:
        The parameters.
    """
    if not (eps > 0 and alpha1 > 0 and alpha2 > 0):
        raise ValueError(f"eso.tune: eps, alpha1, alpha2 must be > 0 (got {eps!r}, {alpha1!r}, {alpha2!r})")
    return EsoParams(bandwidth=math.sqrt(alpha2) / eps)


# --------------------------------------------------------------------------- configuration and properties


@dataclass(frozen=True)
class Config:
    """The ``[estimator.eso]`` table.

    Attributes:
        bandwidth: Observer bandwidth omega0, rad/s (>= 0); 0 = the rule sqrt(alpha2) / eps (:func:`tune`).
    """

    bandwidth: float = param(0.0, unit="rad/s", allowed=">= 0 rad/s (0 = the rule sqrt(alpha2)/eps)",
                             ok=lambda x: x >= 0)


def from_config(config: Config, s, nominal, path, rules) -> EsoParams:
    """The given bandwidth, else the rule."""
    e = s.estimator
    return EsoParams(bandwidth=config.bandwidth) if config.bandwidth else tune(e.eps, e.alpha1, e.alpha2)


def lag(s) -> float:
    """The designs' lag of the velocity estimate, s: 2 eps."""
    return 2.0 * s.estimator.eps


def tuned_fields(params: EsoParams, n: int) -> dict:
    """The table fields that pin ``params`` (the benchmark's frozen protocol)."""
    return {"estimator.eso.bandwidth": float(params.bandwidth)}


def at_bandwidth(w: float, frozen: dict, s) -> dict:
    """The principal parameter at bandwidth ``w`` rad/s: omega0 = w."""
    return {"estimator.eso.bandwidth": w}
