"""Khalil's extended high-gain observer (Freidovich & Khalil 2008), per joint, in error coordinates.

The high-gain school's counterpart of the extended state observer: the thesis' observer (4.3)-(4.4)
with one more state, sigma_hat, which estimates what the nominal model's prediction d misses (payload,
friction, the evaluation point's error), so that the velocity estimate is not biased by it. Per joint i,
with e1 = q_meas - theta_d from the measurement and d = -theta_d'' + F0(p) + G0(p) tau the model
input the loop passes (the same ``d_model`` as the thesis' observer; 0 with ``model_input = False``):

    e1_hat'    = e2_hat               + (alpha1 / eps)   (e1 - e1_hat)
    e2_hat'    = d + sat_M(sigma_hat) + (alpha2 / eps^2) (e1 - e1_hat)
    sigma_hat' =                        (alpha3 / eps^3) (e1 - e1_hat)

(L. B. Freidovich and H. K. Khalil, "Performance recovery of feedback-linearization-based designs",
IEEE Trans. Automatic Control 53(10), 2008, Sec. III, with rho = 2). s^3 + alpha1 s^2 + alpha2 s +
alpha3 must be Hurwitz; the default (3, 3, 1) puts every error pole at -1/eps, the thesis' observer's
pole scale at alpha = (2, 1). The estimation error scales like (eps e1''', eps^2 e1''', eps^3 e1''')
-- one order of eps better than the two-state observer's, whose velocity error is O(eps) times the
model's mismatch -- and its white-noise velocity gain grows like eps^(-3/2) at a fixed sample period,
as the two-state observer's does.

Global boundedness, as in the paper: the extended state is saturated, sat_M(x) = max(-M, min(M, x))
with M_i a bound on the lumped uncertainty (the rule: the error-acceleration bound A_i of
:mod:`vsc_robot.tuning`), so the estimate's peaking of order 1/eps^3 is kept out of e2_hat.

Discretization (as vsc_robot/estimators/eso.py): over one control period h the measured e1 is
interpolated linearly (first-order hold) and d held (zero-order hold); the linear part is integrated
exactly with one matrix exponential, x_k = Phi x_{k-1} + (G0 - G1) e1_{k-1} + G1 e1_k + Gd d_{k-1},
and sigma_hat is clipped to [-M, M] after each step (the saturation acts at the samples). With
alpha = (3, 3, 1), eps = 1 / w0, model input on and the saturation never reached, this is Gao's ESO
(``eso``) at bandwidth w0: the two schools' observers coincide; the rows differ in the parametrization,
the saturation and (``model_input``) the model input.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy.linalg import expm

from vsc_robot.layout import rows
from vsc_robot.parts import param

ROWS = rows("EhgoRows", "e1_hat", "e2_hat", "sigma_hat", "e1_prev", "sigma_max")
SIGNALS: tuple[str, ...] = ("sigma_hat",)
SIGNAL_INFO = {"sigma_hat": ("extended state: the lumped uncertainty's estimate (saturated)", "rad/s^2")}
# mat columns: Phi (3), then the responses to e1_{k-1}, e1_k and d_{k-1}.
_PHI, _G_PREV, _G_NEW, _G_D = 0, 3, 4, 5


@dataclass(frozen=True)
class EhgoParams:
    """Parameters of the extended high-gain observer.

    Attributes:
        eps: epsilon, s (> 0); gains alpha1 / eps, alpha2 / eps^2, alpha3 / eps^3.
        alpha: (alpha1, alpha2, alpha3), s^3 + alpha1 s^2 + alpha2 s + alpha3 Hurwitz.
        sigma_max: Saturation level M of the extended state, rad/s^2 (> 0), per joint or one for all.
        model_input: True: the nominal model's prediction d drives e2_hat'; False: d = 0.
    """

    eps: float = 0.005
    alpha: tuple[float, float, float] = (3.0, 3.0, 1.0)
    sigma_max: tuple[float, ...] | float = math.inf
    model_input: bool = True

    def __post_init__(self):
        a1, a2, a3 = (float(x) for x in self.alpha)
        if not (math.isfinite(self.eps) and self.eps > 0):
            raise ValueError(f"ehgo.eps: must be > 0 s (got {self.eps!r})")
        if not (a1 > 0 and a2 > 0 and a3 > 0 and a1 * a2 > a3):
            raise ValueError(f"ehgo.alpha: must be > 0 with alpha1 alpha2 > alpha3 (Hurwitz), got {self.alpha!r}")
        m = np.atleast_1d(np.asarray(self.sigma_max, float))
        if m.size == 0 or np.any(np.isnan(m)) or np.any(m <= 0):
            raise ValueError(f"ehgo.sigma_max: must be > 0 rad/s^2 per joint (got {self.sigma_max!r})")


def gains(eps: float, alpha) -> np.ndarray:
    """(alpha1 / eps, alpha2 / eps^2, alpha3 / eps^3), units 1/s, 1/s^2, 1/s^3."""
    a1, a2, a3 = (float(x) for x in alpha)
    return np.array([a1 / eps, a2 / eps ** 2, a3 / eps ** 3])


def discretize(eps: float, alpha, h: float, model_input: bool = True) -> np.ndarray:
    """Exact FOH (e1) / ZOH (d) discretization of the linear part; mat, shape (3, 6) (columns above)."""
    if not h > 0:
        raise ValueError(f"control period must be > 0 s (got {h!r})")
    b1, b2, b3 = gains(eps, alpha)
    a = np.array([[-b1, 1.0, 0.0], [-b2, 0.0, 1.0], [-b3, 0.0, 0.0]])
    b = np.array([[b1, 0.0], [b2, 1.0 if model_input else 0.0], [b3, 0.0]])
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


def prepare(params: EhgoParams, n: int, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(st, mat) for n joints at control period h (s): the saturation levels in their row, mat the coefficients."""
    m = np.atleast_1d(np.asarray(params.sigma_max, float))
    if m.size not in (1, n):
        raise ValueError(f"ehgo.sigma_max: must have 1 or {n} values (got {m.size})")
    st = np.zeros((len(ROWS), n))
    st[ROWS.sigma_max] = np.broadcast_to(m, (n,))
    return st, discretize(params.eps, params.alpha, h, params.model_input)


def reset(st: np.ndarray, mat: np.ndarray, e1_hat0: np.ndarray, e2_hat0: np.ndarray) -> None:
    """Initial estimate (e1_hat0, e2_hat0, sigma_hat = 0), shape (n,) each (rad, rad/s)."""
    st[ROWS.e1_hat] = e1_hat0
    st[ROWS.e2_hat] = e2_hat0
    st[ROWS.sigma_hat] = 0.0
    st[ROWS.e1_prev] = 0.0


@numba.njit(cache=True, nogil=True, inline="always")
def update(k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
    """One sample: x_k = Phi x_{k-1} + (G0 - G1) e1_{k-1} + G1 e1_k + Gd d_{k-1}, then sigma_hat clipped.

    Args:
        k: Step index; k == 0 records e1_0 and outputs the reset estimate.
        st: State, shape (len(ROWS), n).
        mat: Coefficients from :func:`discretize`, shape (3, 6).
        q_meas, theta_d, theta_d_dot, d_model: Shape (n,) (rad, rad, rad/s, rad/s^2); d_model is the
            previous step's model prediction, held over the period.
        e1_hat, e2_hat: Outputs, shape (n,), rad and rad/s.
    """
    n = q_meas.shape[0]
    for i in range(n):
        e1 = q_meas[i] - theta_d[i]
        if k > 0:
            x1 = st[ROWS.e1_hat, i]
            x2 = st[ROWS.e2_hat, i]
            x3 = st[ROWS.sigma_hat, i]
            ep = st[ROWS.e1_prev, i]
            d = d_model[i]
            for r in range(3):
                st[ROWS.e1_hat + r, i] = (mat[r, 0] * x1 + mat[r, 1] * x2 + mat[r, 2] * x3 + mat[r, 3] * ep
                                          + mat[r, 4] * e1 + mat[r, 5] * d)
            m = st[ROWS.sigma_max, i]
            if st[ROWS.sigma_hat, i] > m:
                st[ROWS.sigma_hat, i] = m
            elif st[ROWS.sigma_hat, i] < -m:
                st[ROWS.sigma_hat, i] = -m
        st[ROWS.e1_prev, i] = e1
        e1_hat[i] = st[ROWS.e1_hat, i]
        e2_hat[i] = st[ROWS.e2_hat, i]


def tune(eps: float, error_accel: np.ndarray, alpha=(3.0, 3.0, 1.0), model_input: bool = True) -> EhgoParams:
    """The tuning rule: the thesis' eps (every pole at -1/eps for the default alpha), M_i = A_i.

    A_i, the error-acceleration bound of :mod:`vsc_robot.tuning` (the law's authority plus twice the
    payload perturbation), bounds |e1_i''| in the region of interest and so what the extended state
    can need to hold; Levant's L and the Kalman filter's sigma_a come from the same number.

    Args:
        eps: The observer's epsilon, s (> 0).
        error_accel: A_i, shape (n,) or scalar, rad/s^2 (> 0).
        alpha: (alpha1, alpha2, alpha3).
        model_input: See :class:`EhgoParams`.

    Returns:
        The parameters.
    """
    a = np.atleast_1d(np.asarray(error_accel, float))
    return EhgoParams(eps=float(eps), alpha=tuple(float(x) for x in alpha), sigma_max=tuple(float(x) for x in a),
                      model_input=model_input)


# --------------------------------------------------------------------------- configuration and properties


def _hurwitz(a) -> bool:
    return len(a) == 3 and all(x > 0 for x in a) and a[0] * a[1] > a[2]


@dataclass(frozen=True)
class Config:
    """The ``[estimator.ehgo]`` table (eps and model_input are ``[estimator]``'s, shared with high_gain).

    Attributes:
        alpha: (alpha1, alpha2, alpha3), s^3 + alpha1 s^2 + alpha2 s + alpha3 Hurwitz (default (3, 3, 1): all
            poles at -1/eps).
        sigma_max: Saturation level of the extended state per joint, rad/s^2 (> 0); empty = the rule (the
            error-acceleration bound of :mod:`vsc_robot.tuning`).
    """

    alpha: tuple[float, ...] = param((3.0, 3.0, 1.0), allowed="3 values > 0 with alpha1 alpha2 > alpha3 (Hurwitz)",
                                     ok=_hurwitz, whole=True)
    sigma_max: tuple[float, ...] = param((), unit="rad/s^2", allowed="> 0 rad/s^2 per joint (empty: the rule)",
                                         ok=lambda x: x > 0, per_joint=True)


def from_config(config: Config, s, nominal, path, rules) -> EhgoParams:
    """The given saturation levels, else the rule :func:`tune`."""
    e = s.estimator
    if config.sigma_max:
        return EhgoParams(eps=e.eps, alpha=tuple(config.alpha), sigma_max=tuple(config.sigma_max),
                          model_input=e.model_input)
    return tune(e.eps, rules.error_accel_bound(), alpha=tuple(config.alpha), model_input=e.model_input)


def lag(s) -> float:
    """The designs' lag of the velocity estimate, s: alpha1 eps / alpha2 with ``[estimator]``'s alpha1, alpha2, as
    for the high-gain observer (the designs read the shared fields)."""
    e = s.estimator
    return e.alpha1 * e.eps / e.alpha2


def tuned_fields(params: EhgoParams, n: int) -> dict:
    """The table fields that pin ``params`` (the benchmark's frozen protocol)."""
    return {"estimator.ehgo.sigma_max": [float(x) for x in np.broadcast_to(np.asarray(params.sigma_max, float),
                                                                           (n,))]}


def at_bandwidth(w: float, frozen: dict, s) -> dict:
    """The principal parameter at bandwidth ``w`` rad/s: eps = 1 / w (every pole at -w for the default alpha)."""
    return {"estimator.eps": 1.0 / w}


#: The shared ``[estimator]`` fields this kind reads (its parameters as the benchmark's tables show them).
SHARED_FIELDS = ("eps", "model_input")
