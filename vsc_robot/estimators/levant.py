"""Levant's robust exact differentiator (first derivative, |f''| <= L), implicit discretization.

Per joint i the differentiator runs on the measured position error f = e1 = q_meas - theta_d
(rad) and estimates (z0, z1) = (e1, e2). Continuous form (Levant 1998, 2003; lambda1 = 1.5,
lambda0 = 1.1 are Levant's recommended constants for the first derivative):

    z0' = z1 - lambda1 L^(1/2) |z0 - f|^(1/2) sgn(z0 - f)
    z1' =    - lambda0 L       sgn(z0 - f)

exact after a finite time if |f''| <= L.

Discretization: implicit (backward) Euler with the set-valued sign, as designed by
Mojallizadeh, Brogliato & Acary ("Time-discretizations of differentiators: design of implicit
algorithms and comparative analysis", Int. J. Robust Nonlinear Control 31 (2021) 7679-7723; their
"I-STD"). With h the control period and the new sample f_k, the step solves for s = z0_k - f_k

    s + h lambda1 L^(1/2) |s|^(1/2) sgn(s) + h^2 lambda0 L xi = w,   xi in Sgn(s),
    w = z0_{k-1} + h z1_{k-1} - f_k                    (one-step prediction minus sample)

in closed form: if |w| <= b = h^2 lambda0 L then s = 0 and xi = w / b (the discrete sliding set);
else s = sgn(w) r^2 with r >= 0 the root of r^2 + a r = |w| - b, a = h lambda1 L^(1/2), and
xi = sgn(w). Then z1_k = z1_{k-1} - h lambda0 L xi and z0_k = f_k + s.

Why this one and not explicit Euler (which for the first-order differentiator coincides with the
"homogeneous discrete differentiator" of Livne & Levant, Automatica 2014, since no Taylor terms
remain): explicit Euler switches z1 by +-h lambda0 L every step, so its velocity estimate chatters
with an amplitude set by the bound L, whatever the signal's true curvature, and L is a
worst-case bound (transients), typically far above the steady |e1''|. The implicit step instead
enters the sliding set xi in [-1, 1] after a finite number of steps and then stays in it as long
as the signal's second difference satisfies |f_k - 2 f_{k-1} + f_{k-2}| <= lambda0 L h^2; there,
with exact samples,

    z0_k = f_k,   z1_k = (f_k - f_{k-1}) / h    (the backward difference),

so |z1_k - f'(t_k)| <= (h/2) max|f''| + (h^2/6) max|f'''| with the *actual* curvature
(no chattering; tested in tests/test_estimators_known_signals.py). It is stable for any h
(the increments of z1 are bounded by h lambda0 L per step in every branch, so noise cannot
make it diverge), and costs one square root per joint per step. Seeber ("Proper implicit
discretization of arbitrary-order robust exact differentiators", arXiv 2404.02770, 2024)
analyses implicit discretizations of the higher-order differentiators; for the first-order one
used here the closed form above suffices.

Why on e1 and not on q_meas: theta_d is known exactly, so subtracting it before differentiating
removes the known part; L then only has to bound the unknown error acceleration |e1''| =
|q'' - theta_d''|, never more than a bound on |q''| plus max|theta_d''| (triangle inequality), so
for the same guarantee L is smaller, and the differentiator's noise-driven error (of order
(L eta)^(1/2) for noise amplitude eta) is smaller. The initial estimate from ``reset`` is then
directly (e1_hat0, e2_hat0). d_model is not used (the differentiator is model-free).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from vsc_robot.layout import rows
from vsc_robot.parts import param

ROWS = rows("LevantRows", "z0", "z1", "xi", "h", "a", "b", "c")
SIGNALS: tuple[str, ...] = ("xi",)  # the selected sign: |xi| < 1 in the discrete sliding set

# Levant's constants for the first-order differentiator (Levant 2003, Int. J. Control 76(9-10)).
LAMBDA0 = 1.1
LAMBDA1 = 1.5


@dataclass(frozen=True)
class LevantParams:
    """Parameters of the differentiator.

    Attributes:
        L: Bound on the error acceleration |e1_i''| = |q_i'' - theta_d_i''|, rad/s^2 (> 0), one
            value per joint or one for all.
        lambda0: Gain of the sign term (> 1; Levant's 1.1).
        lambda1: Gain of the square-root term (> 0; Levant's 1.5).
    """

    L: tuple[float, ...] | float
    lambda0: float = LAMBDA0
    lambda1: float = LAMBDA1

    def __post_init__(self):
        lv = np.atleast_1d(np.asarray(self.L, float))
        if lv.size == 0 or not np.all(np.isfinite(lv)) or np.any(lv <= 0):
            raise ValueError(f"levant.L: must be > 0 rad/s^2 per joint (got {self.L!r})")
        if not (math.isfinite(self.lambda0) and self.lambda0 > 1.0):
            raise ValueError(f"levant.lambda0: must be > 1 (got {self.lambda0!r})")
        if not (math.isfinite(self.lambda1) and self.lambda1 > 0.0):
            raise ValueError(f"levant.lambda1: must be > 0 (got {self.lambda1!r})")


def prepare(params: LevantParams, n: int, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(st, mat) for n joints at control period h (s); mat is a (1, 1) dummy."""
    if not h > 0:
        raise ValueError(f"control period must be > 0 s (got {h!r})")
    lv = np.atleast_1d(np.asarray(params.L, float))
    if lv.size not in (1, n):
        raise ValueError(f"levant.L: must have 1 or {n} values (got {lv.size})")
    lv = np.broadcast_to(lv, (n,))
    st = np.zeros((len(ROWS), n))
    st[ROWS.h] = h
    st[ROWS.a] = h * params.lambda1 * np.sqrt(lv)
    st[ROWS.b] = h * h * params.lambda0 * lv
    st[ROWS.c] = h * params.lambda0 * lv
    return st, np.zeros((1, 1))


def reset(st: np.ndarray, mat: np.ndarray, e1_hat0: np.ndarray, e2_hat0: np.ndarray) -> None:
    """Initial estimate z0 = e1_hat0 (rad), z1 = e2_hat0 (rad/s), shape (n,) each."""
    st[ROWS.z0] = e1_hat0
    st[ROWS.z1] = e2_hat0
    st[ROWS.xi] = 0.0


@numba.njit(cache=True, nogil=True, inline="always")
def update(k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
    """One sample of the implicit differentiator (module docstring); k == 0 outputs the reset estimate.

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
            f = q_meas[i] - theta_d[i]
            w = st[ROWS.z0, i] + st[ROWS.h, i] * st[ROWS.z1, i] - f
            b = st[ROWS.b, i]
            aw = abs(w)
            if aw <= b:
                s = 0.0
                xi = w / b
            else:
                a = st[ROWS.a, i]
                # Root of r^2 + a r - (|w| - b) = 0 in the cancellation-free form.
                g = aw - b
                r = 2.0 * g / (a + math.sqrt(a * a + 4.0 * g))
                s = r * r if w > 0.0 else -r * r
                xi = 1.0 if w > 0.0 else -1.0
            st[ROWS.z1, i] -= st[ROWS.c, i] * xi
            st[ROWS.z0, i] = f + s
            st[ROWS.xi, i] = xi
        e1_hat[i] = st[ROWS.z0, i]
        e2_hat[i] = st[ROWS.z1, i]


def tune(error_accel: np.ndarray, *, margin: float = 0.25) -> LevantParams:
    """The tuning rule: L_i = (1 + margin) A_i, A_i a bound on |e1_i''| in the region of interest.

    Levant's L must bound the differentiated signal's second derivative, here the error
    acceleration e1'' = q'' - theta_d''. A_i is the largest error acceleration the law can command
    in its region of interest plus the payload perturbation, from the nominal model, the payload
    range and the law's parameters (e.g. vsc_robot.laws.super_twisting.error_accel_authority; for
    the thesis' law, m_i (c_s + m_i c_z) + Sb_max_i + 2 max|z*_i| by the same reasoning): it does not depend on
    the sensor or the true payload.

    Args:
        error_accel: A_i, shape (n,) or scalar, rad/s^2 (> 0).
        margin: Relative margin (>= 0).

    Returns:
        The parameters (Levant's lambda0, lambda1).
    """
    a = np.atleast_1d(np.asarray(error_accel, float))
    if not margin >= 0:
        raise ValueError(f"margin: must be >= 0 (got {margin!r})")
    return LevantParams(L=tuple(float(x) for x in (1.0 + margin) * a))


# --------------------------------------------------------------------------- configuration and properties


@dataclass(frozen=True)
class Config:
    """The ``[estimator.levant]`` table.

    Attributes:
        L: Bound L_i on |e1_i''|, rad/s^2 (> 0), one per joint; empty = the rule :func:`tune`.
        margin: The rule's margin, L = (1 + margin) A (>= 0).
    """

    L: tuple[float, ...] = param((), unit="rad/s^2", allowed="> 0 rad/s^2 per joint (empty: the rule)",
                                 ok=lambda x: x > 0, per_joint=True)
    margin: float = param(0.25, allowed=">= 0", ok=lambda x: x >= 0)


def from_config(config: Config, s, nominal, path, rules) -> LevantParams:
    """The given L, else the rule on the error-acceleration bound of :mod:`vsc_robot.tuning` (``rules``: a
    :class:`vsc_robot.tuning.Rules`, which knows the law's typed parameters)."""
    if config.L:
        return LevantParams(L=tuple(config.L))
    return tune(rules.error_accel_bound(), margin=config.margin)


def lag(s) -> float:
    """The designs' lag of the velocity estimate, s: 2 eps (the differentiator converges in finite time; the
    rule's scale)."""
    return 2.0 * s.estimator.eps


def tuned_fields(params: LevantParams, n: int) -> dict:
    """The table fields that pin ``params`` (the benchmark's frozen protocol)."""
    return {"estimator.levant.L": [float(x) for x in np.broadcast_to(np.asarray(params.L, float), (n,))]}


def at_bandwidth(w: float, frozen: dict, s) -> dict:
    """The principal parameter at bandwidth ``w`` rad/s: L scales like a bandwidth squared from the frozen L,
    whose bandwidth is the rule's sqrt(alpha2) / eps."""
    e = s.estimator
    w_rule = math.sqrt(e.alpha2) / e.eps
    return {"estimator.levant.L": [x * (w / w_rule) ** 2 for x in frozen["estimator.levant.L"]]}
