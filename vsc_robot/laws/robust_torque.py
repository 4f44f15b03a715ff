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
RNEA0(q_p, qd_r, qdd_r), evaluated from one ``computeAllTerms`` at (q_p, qd_r).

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

from vsc_robot.laws.common import cholesky_solve, cholesky_upper, mass_times_plus
from vsc_robot.layout import rows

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
    for i in range(n):
        lam = st[ROWS.lam, i]
        qdd_r[i] = theta_d_ddot[i] - lam * st[ROWS.e2p, i] - st[ROWS.ki, i] * st[ROWS.e1p, i]
        vd = theta_d_dot[i]
        f0 = st[ROWS.fv0, i] * vd + st[ROWS.fc0, i] * math.tanh(vd / st[ROWS.vs, i])
        sw = min(max(st[ROWS.s_hat, i] / st[ROWS.phi, i], -1.0), 1.0)
        fb = -st[ROWS.gain, i] * sw
        st[ROWS.tau_fb, i] = fb
        base[i] = nle[i] + f0 + fb
        tmp[i] = f0  # kept for the model input below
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
