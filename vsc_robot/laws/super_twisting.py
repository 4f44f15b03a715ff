"""Super-twisting (second-order sliding-mode) law with nominal model compensation.

Per joint i, on the sliding variable sigma = m p1 + p2 (rad/s) of the estimate's projection
(p1, p2) (below; the estimate (e1_hat, e2_hat) itself when the projection is off), the law is
the thesis' with its switching term replaced by the super-twisting algorithm (Levant 1993):

    u     = theta_d'' - m p2 - F0(p) + v_st,     F0(p) = -H0(p)^-1 (C0(p) v_p + g0(p))
    v_st  = -k1 |sigma|^(1/2) sgn(sigma) + z,    z' = -k2 sgn(sigma)
    tau   = H0(p) u, clamped to +-tau_max        (tau = H0 (theta_d'' - m p2 + v_st) + nle)

With the nominal model exact at p and the estimate exact, the arm gives sigma' = v_st + Delta,
Delta the lumped perturbation (payload mismatch, estimation error). Then sigma and sigma' reach 0
in finite time if |Delta'| <= C and the gains satisfy, e.g.:

* Levant's setting k1 = 1.5 C^(1/2), k2 = 1.1 C (Levant, Int. J. Control 76, 2003; proven stable
  for |Delta'| <= C by Seeber & Horn, "Stability proof for a well-established super-twisting
  parameter setting", Automatica 84, 2017). It also meets the conditions k2 > C,
  k1 > (k2 + C)^(1/2) that Seeber & Andritsch state for their implicit discretization
  ("Proper implicit discretization of the super-twisting controller - without and with actuator
  saturation", Automatica 173, 2025, eq. 15).
* Moreno & Osorio's Lyapunov conditions ("Strict Lyapunov functions for the super-twisting
  algorithm", IEEE TAC 57, 2012) for |Delta_1| <= delta1 |sigma|^(1/2), |Delta_2'| <= delta2:
  k1 > 2 delta1, k2 > k1 (5 delta1 k1 + 6 delta2 + 4 (delta1 + delta2 / k1)^2) / (2 (k1 - 2 delta1));
  with delta1 = 0, delta2 = C: k2 > 3 C + 2 C^2 / k1^2 (sufficient, more conservative).

:func:`tune` applies Levant's setting to C = max(C_model, C_reach): C_model bounds the slope of
the payload perturbation along the path (:func:`payload_perturbation`, from the nominal model and
the payload range), C_reach makes the square-root term alone reach sigma = 0 from the edge of the
region of interest |sigma| = c_s within a stated time t_r (sigma' = -k1 sigma^(1/2) takes
2 sigma0^(1/2) / k1), so k1 >= 2 c_s^(1/2) / t_r.

Discretization (derived here; same idea as Seeber & Andritsch 2025: implicit in sigma, with the
perturbation's last-period mean taken as known). Over a period the arm gives, with the torque
held, sigma_{k+1} = sigma_k + h (p_k + Dbar_k), p_k = m p2_k + d_model_k the model-predicted
sigma' (the applied, clamped torque) and Dbar_k the perturbation's mean over the period. The
controller measures the last one, h Dbar_{k-1} = sigma_k - sigma_{k-1} - h p_{k-1}, and takes
the super-twisting step implicitly at the predicted next sigma_bar, as if the perturbation kept
that mean:

    sigma_bar + h k1 |sigma_bar|^(1/2) sgn(sigma_bar) + h^2 k2 xi = b,   xi in Sgn(sigma_bar),
    b = sigma_k + h (z_k + Dbar_{k-1}),
    z_{k+1} = z_k - h k2 xi,     v_st = -k1 |sigma_bar|^(1/2) sgn(sigma_bar) + z_{k+1},

solved in closed form (|b| <= h^2 k2: sigma_bar = 0, xi = b / (h^2 k2); else sigma_bar =
sgn(b) r^2, r >= 0 the root of r^2 + h k1 r = |b| - h^2 k2, xi = sgn b). In the discrete sliding
set this is v_st = -sigma_k / h - Dbar_{k-1}: the perturbation's last mean is cancelled and
sigma_{k+1} = h (Dbar_k - Dbar_{k-1}), so |sigma| <= C h^2 (O(h^2): about 6 times smaller than
the explicit Euler integrator's band, whose control also chatters, and far below the O(h |Delta|)
band of an implicit step that ignores Dbar; all tested on a double integrator). The integrator
and the square-root term change by at most h k2 and k1 |b|^(1/2) per step in every branch, so
noise is not amplified by 1/h. Anti-windup: when any torque is clamped, z is held (conditional
integration).

Evaluation point and projection (on by default): with finite projection_cz / projection_cs the
estimate is projected radially onto Omega_s = {|e1|_inf <= c_z, |sigma|_inf <= c_s} (the thesis'
projection, componentwise norm), and the whole law runs on the projection p: the nominal
functions, the damping term m p2 and sigma. So u stays bounded while an estimator peaks (the
thesis' point); inside Omega_s, p is the estimate. Why not the raw estimate: on the thesis'
two-link scenario (payload 1.2 kg, e(0) = (0.2, 0), zero initial estimate, h = 1 ms, gains and
estimators from the tuning rules) the Kalman filter's and the ESO's velocity estimates peak in the
first steps, and the raw law then commands 368 / 1030 N m (Kalman, joints 1 / 2) and 120 / 122 N m
(ESO), against 69 / 6 N m with the true velocity; on the projection every estimator stays at
69-76 / 6-8 N m, and joint 2's error over [2, 2.5] s is below 1e-5 rad instead of 2e-2 rad
(Kalman). Figures from an ad-hoc closed loop (simulated arm, Pinocchio nominal model, these
kernels), before the testbed's loop existed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from vsc_robot.laws.common import cholesky_solve, cholesky_upper, mass_times_plus
from vsc_robot.layout import rows
from vsc_robot.parts import own_table, param

# Logged rows first (consecutive), then parameters, then memory and scratch.
ROWS = rows("SuperTwistingRows", "sigma_hat", "u", "v_st", "z",
            "m", "k1", "k2", "tau_max", "h", "cs", "cz",
            "p1", "p2", "sigma_prev", "pred_prev", "w", "t1", "t2")
SIGNALS: tuple[str, ...] = ("sigma_hat", "u", "v_st", "z")

# Levant's super-twisting constants (k1 = 1.5 sqrt(C), k2 = 1.1 C).
K1_FACTOR = 1.5
K2_FACTOR = 1.1


@dataclass(frozen=True)
class SuperTwistingParams:
    """Parameters of the law (per joint: one value per joint or one for all).

    Attributes:
        surface_slope: m of sigma = m e1 + e2, 1/s (> 0).
        k1: Square-root gain, rad^(1/2) s^(-3/2) (> 0).
        k2: Integrator gain, rad/s^3 (>= 0).
        projection_cz: Omega_s bound on |e1_hat|, rad (> 0; inf: no projection). Default: the
            thesis' (scenario controller.projection_cz).
        projection_cs: Omega_s bound on |sigma_hat|, rad/s (> 0; inf: no projection). Default: the
            thesis' (scenario controller.projection_cs).
    """

    surface_slope: tuple[float, ...] | float
    k1: tuple[float, ...] | float
    k2: tuple[float, ...] | float
    projection_cz: float = 0.5
    projection_cs: float = 1.2

    def __post_init__(self):
        for name, lo_ok in (("surface_slope", lambda x: x > 0), ("k1", lambda x: x > 0), ("k2", lambda x: x >= 0)):
            v = np.atleast_1d(np.asarray(getattr(self, name), float))
            if v.size == 0 or not np.all(np.isfinite(v)) or not all(lo_ok(x) for x in v):
                allowed = ">= 0" if name == "k2" else "> 0"
                raise ValueError(f"super_twisting.{name}: must be finite and {allowed} per joint "
                                 f"(got {getattr(self, name)!r})")
        for name in ("projection_cz", "projection_cs"):
            v = getattr(self, name)
            if not v > 0:
                raise ValueError(f"super_twisting.{name}: must be > 0 (inf: no projection) (got {v!r})")


def _per_joint(value, n: int, name: str) -> np.ndarray:
    v = np.atleast_1d(np.asarray(value, float))
    if v.size not in (1, n):
        raise ValueError(f"super_twisting.{name}: must have 1 or {n} values (got {v.size})")
    return np.broadcast_to(v, (n,))


def prepare(params: SuperTwistingParams, nominal, path, n: int, h: float,
            tau_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(st, mat): parameters in their rows, mat the (n, n) scratch for H0's Cholesky factor.

    nominal and path are not needed (the gains are given; see :func:`tune` for the rule).
    """
    if not h > 0:
        raise ValueError(f"control period must be > 0 s (got {h!r})")
    st = np.zeros((len(ROWS), n))
    st[ROWS.m] = _per_joint(params.surface_slope, n, "surface_slope")
    st[ROWS.k1] = _per_joint(params.k1, n, "k1")
    st[ROWS.k2] = _per_joint(params.k2, n, "k2")
    lim = np.broadcast_to(np.asarray(tau_max, float), (n,))
    if np.any(~(lim > 0)):
        raise ValueError(f"tau_max: must be > 0 N m per joint (+inf: none) (got {lim!r})")
    st[ROWS.tau_max] = lim
    st[ROWS.h] = h
    st[ROWS.cs] = params.projection_cs
    st[ROWS.cz] = params.projection_cz
    return st, np.zeros((n, n))


def reset(st: np.ndarray, mat: np.ndarray) -> None:
    """Zeroes the integrator, the memory of the last step and the logged signals."""
    for name in ("sigma_hat", "u", "v_st", "z", "p1", "p2", "sigma_prev", "pred_prev", "w", "t1", "t2"):
        st[getattr(ROWS, name)] = 0.0
    mat[:] = 0.0


@numba.njit(cache=True, nogil=True, inline="always")
def evaluation_point(st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval):
    """q_eval = theta_d + p1, v_eval = theta_d' + p2: the estimate, radially projected onto Omega_s.

    p1 = s1 e1_hat with s1 = min(1, c_z / |e1_hat|_inf); p2 = s2 (m p1 + e2_hat) - m p1 with
    s2 = min(1, c_s / |m p1 + e2_hat|_inf) (the thesis' projection; c = inf leaves the estimate).
    (p1, p2) is kept in st for :func:`command`, which runs on it this step.
    """
    n = theta_d.shape[0]
    cz = st[ROWS.cz, 0]
    cs = st[ROWS.cs, 0]
    n1 = 0.0
    for i in range(n):
        n1 = max(n1, abs(e1_hat[i]))
    s1 = cz / n1 if n1 > cz else 1.0
    ns = 0.0
    for i in range(n):
        ns = max(ns, abs(st[ROWS.m, i] * e1_hat[i] * s1 + e2_hat[i]))
    s2 = cs / ns if ns > cs else 1.0
    for i in range(n):
        m = st[ROWS.m, i]
        p1 = e1_hat[i] * s1
        p2 = (m * p1 + e2_hat[i]) * s2 - m * p1
        st[ROWS.p1, i] = p1
        st[ROWS.p2, i] = p2
        q_eval[i] = theta_d[i] + p1
        v_eval[i] = theta_d_dot[i] + p2


@numba.njit(cache=True, nogil=True, inline="always")
def command(k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model):
    """The torque of the implicit super-twisting law (module docstring) and the estimator's d_model.

    Args:
        k: Step index (k == 0: no previous step, the last perturbation mean is taken as 0).
        st: State, shape (len(ROWS), n).
        mat: Scratch, shape (n, n).
        theta_d, theta_d_dot, theta_d_ddot: Path, shape (n,) (rad, rad/s, rad/s^2).
        e1_hat, e2_hat: Estimate, shape (n,) (rad, rad/s); the law runs on its projection (p1, p2)
            that :func:`evaluation_point` stored this step (the estimate itself without projection).
        h0: H0 at the evaluation point, shape (n, n), upper triangle valid (kg m^2).
        nle: C0 v_eval + g0 at the evaluation point, shape (n,) (N m).
        g0: g0 at the evaluation point, shape (n,) (unused).
        tau: Output torque, shape (n,), N m, within +-tau_max.
        d_model: Output -theta_d'' + H0^-1 (tau - nle), shape (n,), rad/s^2.
    """
    n = theta_d.shape[0]
    h = st[ROWS.h, 0]
    for i in range(n):
        m = st[ROWS.m, i]
        k1 = st[ROWS.k1, i]
        k2 = st[ROWS.k2, i]
        e2p = st[ROWS.p2, i]
        sigma = m * st[ROWS.p1, i] + e2p
        # h * Dbar_{k-1}: what sigma did beyond the model's prediction over the last period.
        hd = sigma - st[ROWS.sigma_prev, i] - h * st[ROWS.pred_prev, i] if k > 0 else 0.0
        z = st[ROWS.z, i]
        b = sigma + h * z + hd
        bb = h * h * k2
        ab = abs(b)
        if ab <= bb:
            r = 0.0
            xi = b / bb if bb > 0.0 else 0.0
        else:
            a = h * k1
            g = ab - bb
            r = 2.0 * g / (a + math.sqrt(a * a + 4.0 * g))  # sqrt|sigma_bar|
            xi = 1.0 if b > 0.0 else -1.0
        z_new = z - h * k2 * xi
        v = z_new - k1 * r * (1.0 if b > 0.0 else -1.0)
        st[ROWS.sigma_hat, i] = sigma
        st[ROWS.v_st, i] = v
        st[ROWS.t1, i] = z_new
        st[ROWS.w, i] = theta_d_ddot[i] - m * e2p + v
    # tau = H0 w + nle, within the limits.
    clamped = mass_times_plus(h0, st[ROWS.w], nle, st[ROWS.tau_max], tau)
    # u = H0^-1 tau: the law's acceleration command (logged; d_model = -theta_d'' + u - H0^-1 nle).
    cholesky_upper(h0, mat)
    cholesky_solve(mat, tau, st[ROWS.u])
    cholesky_solve(mat, nle, st[ROWS.t2])
    for i in range(n):
        if clamped:
            d_model[i] = -theta_d_ddot[i] + st[ROWS.u, i] - st[ROWS.t2, i]
        else:
            d_model[i] = st[ROWS.w, i] - theta_d_ddot[i]  # exact form of the line above
            st[ROWS.z, i] = st[ROWS.t1, i]
        st[ROWS.sigma_prev, i] = st[ROWS.sigma_hat, i]
        st[ROWS.pred_prev, i] = st[ROWS.m, i] * st[ROWS.p2, i] + d_model[i]


def payload_perturbation(nominal, payload_models, path, t_span: float, *,
                         n_samples: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """The perturbation the integrator must cancel on the path, over the payload range.

    On the path (e = 0), with the arm at payload m, the law's integrator must supply
    z*(t) = H0^-1 (tau_m - tau_0), the torque mismatch between the arm and the nominal model
    mapped by H0^-1 (tau_x = H_x(theta_d) theta_d'' + C_x(theta_d, theta_d') theta_d' +
    g_x(theta_d)). Its size and slope are maximized over t (n_samples points of [0, t_span],
    slope by central differences) and the given payloads.

    Args:
        nominal: The nominal model (vsc_robot.nominal.NominalModel).
        payload_models: NominalModel's of the arm at payloads of the design range (e.g. its ends).
        path: Callable t -> (theta_d, theta_d', theta_d''), arrays of shape (T, n) for t of shape (T,).
        t_span: Duration over which the path is examined, s (> 0).
        n_samples: Grid points (>= 3).

    Returns:
        (max |z*_i|, rad/s^2; max |dz*_i/dt|, rad/s^3), shapes (n,).
    """
    if not (t_span > 0 and n_samples >= 3):
        raise ValueError(f"payload_perturbation: need t_span > 0 and n_samples >= 3 (got {t_span!r}, {n_samples!r})")
    t = np.linspace(0.0, float(t_span), int(n_samples))
    th, thd, thdd = path(t)

    def torque(model, i):
        return model.mass_matrix(th[i]) @ thdd[i] + model.bias(th[i], thd[i])

    tau0 = np.array([torque(nominal, i) for i in range(len(t))])
    h0 = [nominal.mass_matrix(th[i]) for i in range(len(t))]
    size = np.zeros(th.shape[1])
    slope = np.zeros(th.shape[1])
    for model in payload_models:
        zstar = np.array([np.linalg.solve(h0[i], torque(model, i) - tau0[i]) for i in range(len(t))])
        size = np.maximum(size, np.abs(zstar).max(axis=0))
        slope = np.maximum(slope, np.abs(np.gradient(zstar, t, axis=0, edge_order=2)).max(axis=0))
    return size, slope


def tune(perturbation_slope: np.ndarray, surface_slope, *, region_cs: float, reaching_time: float = 0.25,
         margin: float = 0.25, projection_cz: float = 0.5,
         projection_cs: float = 1.2) -> SuperTwistingParams:
    """The tuning rule: Levant's setting k1 = 1.5 C^(1/2), k2 = 1.1 C with C = max(C_model, C_reach).

    C_model = (1 + margin) max |dz*/dt| (:func:`payload_perturbation`); C_reach = (k1_reach / 1.5)^2
    with k1_reach = 2 c_s^(1/2) / t_r, so that the square-root term alone takes sigma from the
    region of interest's edge c_s to 0 within t_r.

    Args:
        perturbation_slope: max |dz*_i/dt|, shape (n,) or scalar, rad/s^3 (>= 0).
        surface_slope: m_i, 1/s (the thesis' sliding surface, kept).
        region_cs: c_s of the region of interest, rad/s (> 0).
        reaching_time: t_r, s (> 0).
        margin: Relative margin on the model's slope (>= 0).
        projection_cz, projection_cs: Omega_s of the projection, rad and rad/s (inf: raw estimate).

    Returns:
        The parameters.
    """
    c_model = (1.0 + margin) * np.atleast_1d(np.asarray(perturbation_slope, float))
    if np.any(~(c_model >= 0)) or not (region_cs > 0 and reaching_time > 0 and margin >= 0):
        raise ValueError(f"super_twisting.tune: need perturbation_slope >= 0, region_cs > 0, reaching_time > 0, "
                         f"margin >= 0 (got {perturbation_slope!r}, {region_cs!r}, {reaching_time!r}, {margin!r})")
    c_reach = (2.0 * math.sqrt(region_cs) / (K1_FACTOR * reaching_time)) ** 2
    c = np.maximum(c_model, c_reach)
    m = np.atleast_1d(np.asarray(surface_slope, float))
    return SuperTwistingParams(surface_slope=tuple(float(x) for x in m),
                               k1=tuple(float(x) for x in K1_FACTOR * np.sqrt(c)),
                               k2=tuple(float(x) for x in K2_FACTOR * c),
                               projection_cz=projection_cz, projection_cs=projection_cs)


def error_accel_authority(params: SuperTwistingParams, perturbation_size: np.ndarray, *, region_cs: float,
                          region_cz: float) -> np.ndarray:
    """A_i: a bound on the error acceleration |e1_i''| under this law in the region of interest.

    e1'' = -m p2 + v_st + Delta with |p2| <= c_s + m c_z, |v_st| <= k1 c_s^(1/2) + |z| and
    |z|, |Delta| about max |z*| (:func:`payload_perturbation`):
    A_i = m_i (c_s + m_i c_z) + k1_i c_s^(1/2) + 2 max |z*_i|. The model-free estimators are tuned
    from it (Levant's L, the Kalman filter's sigma_a): they must follow the accelerations this law
    commands.

    Args:
        params: The law's parameters.
        perturbation_size: max |z*_i|, shape (n,), rad/s^2.
        region_cs: c_s of the region of interest, rad/s (> 0).
        region_cz: c_z of the region of interest, rad (> 0).

    Returns:
        A, shape (n,), rad/s^2.
    """
    zmax = np.atleast_1d(np.asarray(perturbation_size, float))
    n = zmax.size
    m = _per_joint(params.surface_slope, n, "surface_slope")
    k1 = _per_joint(params.k1, n, "k1")
    return m * (region_cs + m * region_cz) + k1 * math.sqrt(region_cs) + 2.0 * zmax


# --------------------------------------------------------------------------- configuration and properties


@dataclass(frozen=True)
class Config:
    """The ``[controller.super_twisting]`` table (the surface slope and the regions are ``[controller]``'s).

    Attributes:
        k1: Square-root gain k1 per joint (> 0); empty = the rule :func:`tune`.
        k2: Integrator gain k2 per joint (>= 0); empty = the rule.
        reaching_time: The rule's reaching time from |sigma| = c_s, s (> 0).
        margin: The rule's margin on the payload perturbation's slope (>= 0).
    """

    k1: tuple[float, ...] = param((), allowed="> 0 per joint (empty: the rule)", ok=lambda x: x > 0, per_joint=True)
    k2: tuple[float, ...] = param((), allowed=">= 0 per joint (empty: the rule)", ok=lambda x: x >= 0,
                                  per_joint=True)
    reaching_time: float = param(0.25, unit="s", allowed="> 0 s", ok=lambda x: x > 0)
    margin: float = param(0.25, allowed=">= 0", ok=lambda x: x >= 0)


#: A sliding-mode law: the ultimate window waits for the reaching phase.
SLIDING = True


def from_config(config: Config, s, nominal, path, rules) -> SuperTwistingParams:
    """The gains: the table's k1 / k2 where given, else the rule on the payload perturbation's slope
    (``rules``: a :class:`vsc_robot.tuning.Rules`)."""
    c = s.controller
    _, slope = rules.payload_perturbation()
    radial = c.nominal_projection == "radial"
    tuned = tune(slope, c.surface_slope, region_cs=c.region_cs, reaching_time=config.reaching_time,
                 margin=config.margin, projection_cz=c.projection_cz if radial else math.inf,
                 projection_cs=c.projection_cs if radial else math.inf)
    n = len(c.surface_slope)
    k1 = config.k1 or tuned.k1
    k2 = config.k2 or tuned.k2
    return SuperTwistingParams(surface_slope=tuple(c.surface_slope),
                               k1=tuple(np.broadcast_to(np.asarray(k1, float), (n,))),
                               k2=tuple(np.broadcast_to(np.asarray(k2, float), (n,))),
                               projection_cz=tuned.projection_cz, projection_cs=tuned.projection_cs)


def accel_authority(s, params: SuperTwistingParams, rules) -> np.ndarray:
    """The error acceleration this law can command in the region of interest, rad/s^2, shape (n,):
    m (c_s + m c_z) + k1 c_s^(1/2) (:func:`error_accel_authority` without the perturbation)."""
    c = s.controller
    m = np.asarray(c.surface_slope, float)
    return m * (c.region_cs + m * c.region_cz) + np.asarray(params.k1, float) * math.sqrt(c.region_cs)


def error_time_constant(s) -> float:
    """On sigma = m e1 + e2 = 0, e1' = -m e1: 1 / min m, s."""
    return 1.0 / min(s.controller.surface_slope)


def tuned_fields(params: SuperTwistingParams, n: int) -> dict:
    """The table fields that pin ``params`` (the benchmark's frozen protocol)."""
    return {"controller.super_twisting.k1": [float(x) for x in params.k1],
            "controller.super_twisting.k2": [float(x) for x in params.k2]}
