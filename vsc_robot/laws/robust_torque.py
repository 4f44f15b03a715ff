"""Robust law in torque space (Slotine & Li), with the thesis' output-feedback safeguards.

The law of Slotine & Li ("On the adaptive control of robot manipulators", IJRR 6(3), 1987;
*Applied Nonlinear Control*, 1991, ch. 9.2-9.3) and of Spong's robust design ("On the robust
control of robot manipulators", IEEE TAC 37(11), 1992), with a boundary layer (Slotine 1985), a
bounded integral term and the thesis' projections of the estimate (Oh 1994, Ch. 4). Per control
step, on the estimate (e1_hat, e2_hat) and the integral z (rad s) of the projected position error:

    e1p   = sat(e1_hat, c_z)                                  (componentwise)
    s     = sat(e2_hat + Lambda e1p + k_I z, c_s),  e2p = s - Lambda e1p - k_I z
    qd_r  = theta_d'  - Lambda e1p - k_I z                    (reference velocity)
    qdd_r = theta_d'' - Lambda e2p - k_I e1p                  (its derivative on the estimate)
    tau   = H0(q_p) qdd_r + C0(q_p, qd_r) qd_r + g0(q_p) + f0(t) - k sat(s / phi)
    f0    = F_v0 theta_d' + F_c0 tanh(theta_d' / v_s)         (nominal friction, DESIRED velocity)
    z'    = e1p, held while a torque limit clamps, and |k_I z| <= z_lim (anti-windup)

then clamped to the known effort limits. q_p = theta_d + e1p; H0 includes the nominal rotor
inertia (Pinocchio ``model.armature``); H0 qdd_r + C0 qd_r + g0 is one inverse-dynamics term,
RNEA0(q_p, qd_r, qdd_r), evaluated from the nominal terms at (q_p, qd_r) (H0 and C0 qd_r + g0: crba and rnea).

**No ratio condition.** With the energy V = 1/2 s^T H(q) s and the skew symmetry of H' - 2C,

    V' = s^T (Delta - k sat(s / phi)) - s^T F_v s,
    Delta = RNEA0 - RNEA(q, qd_r, qdd_r) + f0 - f(qd) + F_v s - C(q, s) qd_r,

so the torque-space gain k_i only has to exceed a bound on |Delta_i| (the torque mismatch of the
payload, link masses, rotor inertia and friction over the region the loop stays in): nothing of
the form ||H0^-1 H - I|| < 1 (the thesis' Assumption 4.1) is needed, which is what lets one design
cover 0-5 kg on a UR5. :func:`vsc_robot.design.robust_torque_design` computes the bound and
k_i = (1 + margin) max |Delta_i|, phi_i from the loop's delay, and the worst-case torque per joint.

**Output feedback.** Every quantity above is a saturated function of the estimate (e1p, s and z
are bounded by c_z, c_s and z_lim; theta_d and its derivatives by the path), so tau is globally
bounded whatever the observer does: its peaking cannot reach the plant (the thesis' safeguard).
Inside the region |e1| <= c_z, |s| <= c_s the projections are inactive and the law is the
state-feedback law, whose performance the high-gain observer recovers as eps -> 0
(Atassi & Khalil, IEEE TAC 44(9), 1999).

**Why the friction is compensated on the desired velocity.** f0 depends on t only: a bounded
feed-forward that the estimate cannot make peak, chatter or switch with the observer's noise
(a Coulomb term on qd_hat would flip sign with every noisy velocity estimate near rest, feeding a
2 F_c square wave into the loop). What it leaves, f(qd) - f0, is bounded over the region and
counted in Delta: at most F_c0 (1 - |tanh|) + dF_c where the desired speed exceeds the region's
velocity error (qd then has the sign of theta_d'), at most F_c0 |tanh| + F_c0 + dF_c near a
reversal. The viscous part F_v (qd - qd_r) = F_v s is dissipative and helps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from vsc_robot.laws.common import cholesky_solve, cholesky_upper, mass_times_plus, nominal_friction
from vsc_robot.layout import rows
from vsc_robot.parts import own_table, param

# Logged rows first (consecutive), then parameters, then scratch.
ROWS = rows("RobustTorqueRows",
            "s_hat", "tau_fb", "z",
            "lam", "ki", "z_lim", "gain", "phi", "cz", "cs", "fc0", "fv0", "vs", "tau_max", "h",
            "e1p", "e2p", "qd_r", "qdd_r", "base", "tmp", "tmp2")
SIGNALS = ("s_hat", "tau_fb", "z")
SIGNAL_INFO = {
    "s_hat": ("projected sliding variable e2p + Lambda e1p + k_I z", "rad/s"),
    "tau_fb": ("robust feedback torque -k sat(s / phi)", "N m"),
    "z": ("integral of the projected position error", "rad s"),
}


@dataclass(frozen=True)
class RobustTorqueParams:
    """The law's parameters (per joint unless stated).

    Attributes:
        surface_slope: Lambda_i, 1/s (> 0).
        gain: k_i, the robust torque, N m (> 0).
        boundary_layer: phi_i, rad/s (> 0).
        integral_gain: k_I, 1/s^2 (>= 0; scalar): s = e2 + Lambda e1 + k_I z.
        integral_limit: z_lim, bound on |k_I z|, rad/s (>= 0; scalar).
        projection_cz: c_z,i, bound of the projected e1, rad.
        projection_cs: c_s,i, bound of the projected s, rad/s.
        coulomb0: F_c0, nominal Coulomb friction, N m.
        viscous0: F_v0, nominal viscous friction, N m s/rad.
        friction_velocity: v_s of tanh(theta_d' / v_s), rad/s (> 0; scalar).
    """

    surface_slope: tuple[float, ...]
    gain: tuple[float, ...]
    boundary_layer: tuple[float, ...]
    integral_gain: float = 0.0
    integral_limit: float = 0.0
    projection_cz: tuple[float, ...] = ()
    projection_cs: tuple[float, ...] = ()
    coulomb0: tuple[float, ...] = ()
    viscous0: tuple[float, ...] = ()
    friction_velocity: float = 0.01


def prepare(params: RobustTorqueParams, nominal, path, n: int, h: float,
            tau_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parameter rows, and ``mat`` = the (n, n) Cholesky scratch."""
    st = np.zeros((len(ROWS), n))
    st[ROWS.lam] = params.surface_slope
    st[ROWS.gain] = params.gain
    st[ROWS.phi] = params.boundary_layer
    st[ROWS.ki] = params.integral_gain
    st[ROWS.z_lim] = params.integral_limit
    st[ROWS.cz] = params.projection_cz
    st[ROWS.cs] = params.projection_cs
    st[ROWS.fc0] = params.coulomb0 if len(params.coulomb0) else 0.0
    st[ROWS.fv0] = params.viscous0 if len(params.viscous0) else 0.0
    st[ROWS.vs] = params.friction_velocity
    st[ROWS.tau_max] = tau_max
    st[ROWS.h] = h
    return st, np.zeros((n, n))


def reset(st: np.ndarray, mat: np.ndarray) -> None:
    """Clears the integral, the signals and the scratch."""
    st[ROWS.s_hat:ROWS.z + 1] = 0.0
    st[ROWS.e1p:] = 0.0
    mat[:] = 0.0


@numba.njit(cache=True, nogil=True, inline="always")
def evaluation_point(st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval):
    """q_p = theta_d + e1p and the reference velocity qd_r (module docstring); stores e1p, e2p, s."""
    n = st.shape[1]
    for i in range(n):
        lam = st[ROWS.lam, i]
        cz = st[ROWS.cz, i]
        cs = st[ROWS.cs, i]
        iz = st[ROWS.ki, i] * st[ROWS.z, i]
        e1p = min(max(e1_hat[i], -cz), cz)
        s = min(max(e2_hat[i] + lam * e1p + iz, -cs), cs)
        st[ROWS.e1p, i] = e1p
        st[ROWS.e2p, i] = s - lam * e1p - iz
        st[ROWS.s_hat, i] = s
        qd_r = theta_d_dot[i] - lam * e1p - iz
        st[ROWS.qd_r, i] = qd_r
        q_eval[i] = theta_d[i] + e1p
        v_eval[i] = qd_r


@numba.njit(cache=True, nogil=True, inline="always")
def command(k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model):
    """tau = H0 qdd_r + nle(q_p, qd_r) + f0 - k sat(s / phi), clamped; d_model; the integral's step."""
    n = st.shape[1]
    qdd_r = st[ROWS.qdd_r]
    base = st[ROWS.base]
    tmp = st[ROWS.tmp]
    nominal_friction(theta_d_dot, st[ROWS.fc0], st[ROWS.fv0], st[ROWS.vs], tmp)  # f0, kept for the model input
    for i in range(n):
        lam = st[ROWS.lam, i]
        qdd_r[i] = theta_d_ddot[i] - lam * st[ROWS.e2p, i] - st[ROWS.ki, i] * st[ROWS.e1p, i]
        sw = min(max(st[ROWS.s_hat, i] / st[ROWS.phi, i], -1.0), 1.0)
        fb = -st[ROWS.gain, i] * sw
        st[ROWS.tau_fb, i] = fb
        base[i] = nle[i] + tmp[i] + fb
    clamped = mass_times_plus(h0, qdd_r, base, st[ROWS.tau_max], tau)
    # The estimators' model input: -theta_d'' + H0^-1 (tau - nle - f0) with the torque applied.
    chol = mat
    cholesky_upper(h0, chol)
    tmp2 = st[ROWS.tmp2]
    for i in range(n):
        tmp2[i] = tau[i] - nle[i] - tmp[i]
    cholesky_solve(chol, tmp2, tmp)
    for i in range(n):
        d_model[i] = -theta_d_ddot[i] + tmp[i]
    # Integral with conditional integration (held while any torque is clamped) and a bound.
    if not clamped:
        for i in range(n):
            ki = st[ROWS.ki, i]
            if ki > 0.0:
                lim = st[ROWS.z_lim, i] / ki
                z = st[ROWS.z, i] + st[ROWS.h, i] * st[ROWS.e1p, i]
                st[ROWS.z, i] = min(max(z, -lim), lim)


# --------------------------------------------------------------------------- configuration and properties


@dataclass(frozen=True)
class Config:
    """The ``[controller.robust_torque]`` table (Lambda is ``[controller]``'s ``surface_slope``).

    Attributes:
        gain: Robust torque k_i per joint, N m (> 0); empty = the design
            (:func:`vsc_robot.design.robust_torque_design`: (1 + margin) times the bound on the torque
            mismatch over the region).
        boundary_layer: phi_i per joint, rad/s (> 0); empty = the design (k_i / G_i, G_i the loop's gain rule).
        integral_gain: k_I of s = e2 + Lambda e1 + k_I z, 1/s^2 (>= 0; 0 = no integral).
        integral_limit: Bound on |k_I z|, rad/s (>= 0).
        friction_velocity: v_s of the smooth Coulomb term tanh(theta_d' / v_s), rad/s (> 0).
        loop_bandwidth: The gain rule's velocity-loop bandwidth w_v, rad/s (>= 0; 0 = the rule
            w_v = (pi / 4) / tau_loop from the loop's delays, see the design).
        margin: Relative margin of k over the mismatch bound (> 0).
        cz: Per-joint bound c_z,i of the projected e1 (and of the design's region), rad (> 0); empty =
            ``controller.projection_cz`` for every joint.
        cs: Per-joint bound c_s,i of the projected s, rad/s (> 0); empty = ``controller.projection_cs``.
    """

    gain: tuple[float, ...] = param((), unit="N m", allowed="> 0 N m per joint (empty: the design)",
                                    ok=lambda x: x > 0, per_joint=True)
    boundary_layer: tuple[float, ...] = param((), unit="rad/s", allowed="> 0 rad/s per joint (empty: the design)",
                                              ok=lambda x: x > 0, per_joint=True)
    integral_gain: float = param(0.0, unit="1/s^2", allowed=">= 0 1/s^2", ok=lambda x: x >= 0)
    integral_limit: float = param(0.0, unit="rad/s", allowed=">= 0 rad/s", ok=lambda x: x >= 0)
    friction_velocity: float = param(0.02, unit="rad/s", allowed="> 0 rad/s", ok=lambda x: x > 0)
    loop_bandwidth: float = param(0.0, unit="rad/s", allowed=">= 0 rad/s (0 = the rule)", ok=lambda x: x >= 0)
    margin: float = param(0.25, allowed="> 0", ok=lambda x: x > 0)
    cz: tuple[float, ...] = param((), unit="rad", allowed="> 0 rad per joint (empty: projection_cz)",
                                  ok=lambda x: x > 0, per_joint=True)
    cs: tuple[float, ...] = param((), unit="rad/s", allowed="> 0 rad/s per joint (empty: projection_cs)",
                                  ok=lambda x: x > 0, per_joint=True)


#: A sliding-mode law (on s = 0): the ultimate window waits for the reaching phase.
SLIDING = True


def table(s) -> Config:
    """The scenario's ``[controller.robust_torque]`` table (its defaults when the file gives none)."""
    return own_table(s, _this())


def _this():
    import sys

    return sys.modules[__name__]


def region(s, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(c_z, c_s) per joint: the table's ``cz`` / ``cs``, else ``controller.projection_cz`` / ``projection_cs``."""
    c, t = s.controller, table(s)
    cz = np.asarray(t.cz, float) if t.cz else np.full(n, float(c.projection_cz))
    cs = np.asarray(t.cs, float) if t.cs else np.full(n, float(c.projection_cs))
    return cz, cs


def from_config(config: Config, s, nominal, path, rules) -> RobustTorqueParams:
    """The law's parameters: the table's gain / boundary_layer where given, else the design
    (``rules.robust_design()``, :class:`vsc_robot.tuning.Rules`)."""
    c, n = s.controller, nominal.n_joints
    if config.gain and config.boundary_layer:
        gain, phi = np.asarray(config.gain, float), np.asarray(config.boundary_layer, float)
    else:
        d = rules.robust_design()
        gain = np.asarray(config.gain, float) if config.gain else d.gain
        phi = np.asarray(config.boundary_layer, float) if config.boundary_layer else gain / d.loop_gain
    nm = s.nominal
    cz, cs = region(s, n)
    return RobustTorqueParams(
        surface_slope=tuple(float(x) for x in c.surface_slope), gain=tuple(float(x) for x in gain),
        boundary_layer=tuple(float(x) for x in phi), integral_gain=config.integral_gain,
        integral_limit=config.integral_limit, projection_cz=tuple(cz), projection_cs=tuple(cs),
        coulomb0=_per_joint_tuple(nm.coulomb_friction, n), viscous0=_per_joint_tuple(nm.viscous_friction, n),
        friction_velocity=config.friction_velocity)


def tuned_fields(params: RobustTorqueParams, n: int) -> dict:
    """The table fields that pin the design's gains (the benchmark's frozen protocol: k and phi designed on the
    tuning condition, not re-designed for a judged condition's delay)."""
    return {"controller.robust_torque.gain": [float(x) for x in params.gain],
            "controller.robust_torque.boundary_layer": [float(x) for x in params.boundary_layer]}


def _per_joint_tuple(value, n: int) -> tuple[float, ...]:
    """A field given as one value or one per joint, as n values."""
    return tuple(float(v) for v in value) if isinstance(value, tuple) else (float(value),) * n


def accel_authority(s, params: RobustTorqueParams, rules) -> np.ndarray:
    """The error acceleration this law can command in its region, rad/s^2, shape (n,):
    Lambda (c_s + Lambda c_z) + k_I c_z + phi w_v (k / H_ii,min = phi w_v, the design's robust acceleration)."""
    m = np.asarray(s.controller.surface_slope, float)
    d = rules.robust_design()
    cz, cs = region(s, len(m))
    return m * (cs + m * cz) + table(s).integral_gain * cz + d.boundary_layer * d.loop_bandwidth


def error_time_constant(s) -> float:
    """On s = 0: e1'' + Lambda e1' + k_I e1 = 0, the slowest root's time constant, s."""
    lam, ki = min(s.controller.surface_slope), table(s).integral_gain
    return 1.0 / (lam if ki <= 0 else (lam - math.sqrt(max(lam * lam - 4 * ki, 0.0))) / 2.0)


#: The law has its own robust design, certified by ``vsc-robot certify`` (``vsc-robot design`` reports it).
CERTIFIED_DESIGN = True
