"""Steady-state Kalman filter per joint on a constant-velocity, white-acceleration model.

Per joint i, on the measured position error y_k = q_meas_k - theta_d_k (rad), the state
x = (e1, e2) follows the discrete white noise acceleration model (DWNA: the error acceleration is
constant over each period and independent between periods, variance sigma_a^2):

    x_k = F x_{k-1} + G a_{k-1},   F = [[1, h], [0, 1]],  G = [h^2/2, h],  Q = sigma_a^2 G G^T
    y_k = e1_k + v_k,              R = noise_std^2 + quantization^2 / 12 (+ a floor, below)

(Bar-Shalom, Li & Kirubarajan, "Estimation with Applications to Tracking and Navigation", Wiley
2001, Sec. 6.3.2). The filter predicts and corrects every sample with the steady-state gain

    x_k^- = F x_{k-1},   x_k = x_k^- + K (y_k - e1_k^-),   K = P^- H^T (H P^- H^T + R)^-1,

P^- the prior covariance solving the discrete algebraic Riccati equation (scipy.linalg.
solve_discrete_are, once in :func:`prepare`). For this model K = (alpha, beta / h) is the
alpha-beta filter whose gains Kalata gave in closed form from the tracking index
lambda = sigma_a h^2 / sigma_r ("The tracking index: a generalized parameter for alpha-beta and
alpha-beta-gamma target trackers", IEEE Trans. AES 20(2), 1984): the tests check the Riccati
solution against it.

Why constant velocity + white acceleration and not constant acceleration: its one parameter is an
acceleration, the same physical quantity Levant's L bounds (the error acceleration e1'' the law
demands), so the two model-free estimators are tuned from one number by one rule; and the gains
are known in closed form. The model ignores d_model (the Kalman filter is the model-free,
noise-aware comparison; the ESO is the model-based one).

Measurement-variance floor: with a clean sensor R = 0 and the steady-state filter tends to
alpha = 1, beta = 2, whose velocity estimate has an undamped pole at z = -1. The filter therefore
never assumes a measurement more precise than the model's own one-step position scale:
R_floor = (sigma_a h^2 / lambda_max)^2, i.e. the tracking index is at most lambda_max
(default 1: poles of modulus 0.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy.linalg import solve_discrete_are

from vsc_robot.layout import rows
from vsc_robot.parts import param

ROWS = rows("KalmanRows", "e1_hat", "e2_hat", "gain_pos", "gain_vel", "h")
SIGNALS: tuple[str, ...] = ()


@dataclass(frozen=True)
class KalmanParams:
    """Parameters of the filter.

    Attributes:
        accel_std: sigma_a, the error acceleration's standard deviation in the model, rad/s^2
            (> 0), one value per joint or one for all (the process-noise parameter).
        meas_var: R from the sensor, rad^2 (>= 0): noise_std^2 + quantization^2 / 12
            (:func:`measurement_variance`).
        max_tracking_index: lambda_max of the variance floor (> 0), see the module docstring.
    """

    accel_std: tuple[float, ...] | float
    meas_var: float = 0.0
    max_tracking_index: float = 1.0

    def __post_init__(self):
        a = np.atleast_1d(np.asarray(self.accel_std, float))
        if a.size == 0 or not np.all(np.isfinite(a)) or np.any(a <= 0):
            raise ValueError(f"kalman.accel_std: must be > 0 rad/s^2 per joint (got {self.accel_std!r})")
        if not (math.isfinite(self.meas_var) and self.meas_var >= 0):
            raise ValueError(f"kalman.meas_var: must be >= 0 rad^2 (got {self.meas_var!r})")
        if not (math.isfinite(self.max_tracking_index) and self.max_tracking_index > 0):
            raise ValueError(f"kalman.max_tracking_index: must be > 0 (got {self.max_tracking_index!r})")


def measurement_variance(noise_std: float, quantization: float) -> float:
    """R of a sensor with white noise (std, rad) and uniform quantization (step, rad): std^2 + step^2/12."""
    return float(noise_std) ** 2 + float(quantization) ** 2 / 12.0


def model_matrices(accel_std: float, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F, H, Q) of the DWNA model, shapes (2, 2), (1, 2), (2, 2)."""
    f = np.array([[1.0, h], [0.0, 1.0]])
    g = np.array([[0.5 * h * h], [h]])
    return f, np.array([[1.0, 0.0]]), accel_std ** 2 * (g @ g.T)


def effective_meas_var(params: KalmanParams, accel_std: float, h: float) -> float:
    """R used by the filter: the sensor's plus the floor (sigma_a h^2 / lambda_max)^2, rad^2."""
    return params.meas_var + (accel_std * h * h / params.max_tracking_index) ** 2


def steady_state(accel_std: float, meas_var: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state gain K (2,) and prior covariance P^- (2, 2) of the DWNA filter."""
    f, hm, q = model_matrices(accel_std, h)
    r = np.array([[meas_var]])
    p = solve_discrete_are(f.T, hm.T, q, r)  # filtering DARE in the control form (duality)
    k = (p @ hm.T) / (hm @ p @ hm.T + r)
    return k[:, 0], p


def kalata_gains(tracking_index: float) -> tuple[float, float]:
    """Kalata's closed-form steady-state alpha, beta of the DWNA filter (K = (alpha, beta / h))."""
    lam = float(tracking_index)
    root = math.sqrt(lam * lam + 8.0 * lam)
    alpha = -(lam * lam + 8.0 * lam - (lam + 4.0) * root) / 8.0
    beta = (lam * lam + 4.0 * lam - lam * root) / 4.0
    return alpha, beta


def prepare(params: KalmanParams, n: int, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(st, mat) for n joints at control period h (s): the steady-state gains, computed once."""
    if not h > 0:
        raise ValueError(f"control period must be > 0 s (got {h!r})")
    a = np.atleast_1d(np.asarray(params.accel_std, float))
    if a.size not in (1, n):
        raise ValueError(f"kalman.accel_std: must have 1 or {n} values (got {a.size})")
    a = np.broadcast_to(a, (n,))
    st = np.zeros((len(ROWS), n))
    st[ROWS.h] = h
    for i in range(n):
        k, _ = steady_state(float(a[i]), effective_meas_var(params, float(a[i]), h), h)
        st[ROWS.gain_pos, i], st[ROWS.gain_vel, i] = k
    return st, np.zeros((1, 1))


def reset(st: np.ndarray, mat: np.ndarray, e1_hat0: np.ndarray, e2_hat0: np.ndarray) -> None:
    """Initial estimate (rad, rad/s), shape (n,) each."""
    st[ROWS.e1_hat] = e1_hat0
    st[ROWS.e2_hat] = e2_hat0


@numba.njit(cache=True, nogil=True, inline="always")
def update(k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
    """Predict with F, correct with the steady-state gain; k == 0 outputs the reset estimate.

    Args:
        k: Step index.
        st: State, shape (len(ROWS), n).
        mat: Unused (1, 1).
        q_meas, theta_d, theta_d_dot, d_model: Shape (n,); theta_d_dot and d_model unused.
        e1_hat, e2_hat: Outputs, shape (n,), rad and rad/s.
    """
    n = q_meas.shape[0]
    for i in range(n):
        if k > 0:
            e2p = st[ROWS.e2_hat, i]
            e1p = st[ROWS.e1_hat, i] + st[ROWS.h, i] * e2p
            innov = q_meas[i] - theta_d[i] - e1p
            st[ROWS.e1_hat, i] = e1p + st[ROWS.gain_pos, i] * innov
            st[ROWS.e2_hat, i] = e2p + st[ROWS.gain_vel, i] * innov
        e1_hat[i] = st[ROWS.e1_hat, i]
        e2_hat[i] = st[ROWS.e2_hat, i]


def tune(error_accel: np.ndarray, meas_var: float = 0.0) -> KalmanParams:
    """The tuning rule: sigma_a,i = A_i, the bound on |e1_i''| in the region of interest.

    Bar-Shalom et al. (2001, Sec. 6.3.2) size the DWNA process noise by the largest acceleration
    a_M the model must follow (sigma_a between 0.5 a_M and a_M, as recalled here); the upper end
    is taken, with a_M = A_i the same error-acceleration bound Levant's L is derived from (the
    law's authority plus the payload perturbation, see vsc_robot.estimators.levant.tune).
    meas_var is not tuned: it is the sensor's (:func:`measurement_variance`).

    Args:
        error_accel: A_i, shape (n,) or scalar, rad/s^2 (> 0).
        meas_var: The sensor's R, rad^2.

    Returns:
        The parameters.
    """
    a = np.atleast_1d(np.asarray(error_accel, float))
    return KalmanParams(accel_std=tuple(float(x) for x in a), meas_var=float(meas_var))


# --------------------------------------------------------------------------- configuration and properties


@dataclass(frozen=True)
class Config:
    """The ``[estimator.kalman]`` table.

    Attributes:
        accel_std: Process noise sigma_a per joint, rad/s^2 (> 0); empty = the rule :func:`tune`.
        meas_var: Measurement variance R, rad^2 (>= 0); < 0 (the default) = the judged sensor's datasheet,
            noise_std^2 + quantization^2 / 12 (the benchmark's frozen protocol sets it from the tuning
            condition instead).
    """

    accel_std: tuple[float, ...] = param((), unit="rad/s^2", allowed="> 0 rad/s^2 per joint (empty: the rule)",
                                         ok=lambda x: x > 0, per_joint=True)
    meas_var: float = param(-1.0, unit="rad^2")


def from_config(config: Config, s, nominal, path, rules) -> KalmanParams:
    """The given values, else the rule and the sensor's datasheet variance."""
    r = (measurement_variance(s.sensor.noise_std, s.sensor.quantization) if config.meas_var < 0
         else config.meas_var)
    if config.accel_std:
        return KalmanParams(accel_std=tuple(config.accel_std), meas_var=r)
    return tune(rules.error_accel_bound(), meas_var=r)


def lag(s) -> float:
    """The designs' lag of the velocity estimate, s: 2 eps."""
    return 2.0 * s.estimator.eps


def tuned_fields(params: KalmanParams, n: int) -> dict:
    """The table fields that pin ``params`` (the benchmark's frozen protocol); R is the tuning condition's."""
    return {"estimator.kalman.accel_std": [float(x) for x in np.broadcast_to(np.asarray(params.accel_std, float),
                                                                             (n,))],
            "estimator.kalman.meas_var": float(params.meas_var)}


def at_bandwidth(w: float, frozen: dict, s) -> dict:
    """The principal parameter at bandwidth ``w`` rad/s: R = (max sigma_a / w^2)^2 (the filter's bandwidth
    grows like (sigma_a^2 / R)^(1/4))."""
    return {"estimator.kalman.meas_var": (max(frozen["estimator.kalman.accel_std"]) / (w * w)) ** 2}
