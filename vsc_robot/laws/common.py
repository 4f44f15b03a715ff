"""Small numba helpers the laws share: Cholesky of H0, solves, the model input of the estimators."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, inline="always")
def cholesky_upper(h0, chol):
    """Lower Cholesky factor L (L L^T = H0) into the first n columns of ``chol``, from H0's upper triangle.

    Pinocchio fills only the upper triangle of its mass matrix; it is read as h0[j, i] for j <= i.
    """
    n = h0.shape[0]
    for i in range(n):
        for j in range(i + 1):
            acc = h0[j, i]
            for k in range(j):
                acc -= chol[i, k] * chol[j, k]
            chol[i, j] = math.sqrt(acc) if i == j else acc / chol[j, j]


@numba.njit(cache=True, nogil=True, inline="always")
def cholesky_solve(chol, b, out):
    """Solves L L^T x = b for x into ``out`` (L lower-triangular in the first n columns of ``chol``)."""
    n = b.shape[0]
    for i in range(n):
        acc = b[i]
        for j in range(i):
            acc -= chol[i, j] * out[j]
        out[i] = acc / chol[i, i]
    for i in range(n - 1, -1, -1):
        acc = out[i]
        for j in range(i + 1, n):
            acc -= chol[j, i] * out[j]
        out[i] = acc / chol[i, i]


@numba.njit(cache=True, nogil=True, inline="always")
def cholesky_solve2(chol, b1, b2, out1, out2):
    """:func:`cholesky_solve` for two right-hand sides at once: the same operations for each (bit for bit), the
    two substitutions interleaved so that their division chains overlap."""
    n = b1.shape[0]
    for i in range(n):
        acc1 = b1[i]
        acc2 = b2[i]
        for j in range(i):
            acc1 -= chol[i, j] * out1[j]
            acc2 -= chol[i, j] * out2[j]
        out1[i] = acc1 / chol[i, i]
        out2[i] = acc2 / chol[i, i]
    for i in range(n - 1, -1, -1):
        acc1 = out1[i]
        acc2 = out2[i]
        for j in range(i + 1, n):
            acc1 -= chol[j, i] * out1[j]
            acc2 -= chol[j, i] * out2[j]
        out1[i] = acc1 / chol[i, i]
        out2[i] = acc2 / chol[i, i]


@numba.njit(cache=True, nogil=True, inline="always")
def clamp_torque(tau, tau_max):
    """tau_i <- sat[-L_i, L_i](tau_i) in place; returns True if any joint was clamped."""
    clamped = False
    for i in range(tau.shape[0]):
        lim = tau_max[i]
        if tau[i] > lim:
            tau[i], clamped = lim, True
        elif tau[i] < -lim:
            tau[i], clamped = -lim, True
    return clamped


@numba.njit(cache=True, nogil=True, inline="always")
def model_input(chol, tau, nle, theta_d_ddot, scratch, d_model):
    """d_model = -theta_d'' + H0^-1 (tau - nle): the nominal e2' under the applied torque.

    Args:
        chol: Cholesky factor of H0 (from :func:`cholesky_upper`).
        tau: Applied torque, shape (n,), N m.
        nle: C0 v + g0 at the evaluation point, shape (n,), N m.
        theta_d_ddot: shape (n,), rad/s^2.
        scratch: shape (2, n) workspace.
        d_model: output, shape (n,), rad/s^2.
    """
    n = tau.shape[0]
    for i in range(n):
        scratch[0, i] = tau[i] - nle[i]
    cholesky_solve(chol, scratch[0], scratch[1])
    for i in range(n):
        d_model[i] = -theta_d_ddot[i] + scratch[1, i]


@dataclass(frozen=True)
class SecondOrderGainRule:
    """The gain rule of the linear laws: a second-order error response e1'' + 2 zeta w e1' + w^2 e1 = 0, and
    their nominal friction feed-forward (:func:`nominal_friction`).

    Attributes:
        bandwidth: omega_n, rad/s (> 0).
        damping_ratio: zeta (> 0).
        coulomb0: F_c0 per joint, the nominal Coulomb friction (``nominal.coulomb_friction``), N m (empty: 0).
        viscous0: F_v0 per joint, the nominal viscous friction (``nominal.viscous_friction``), N m s/rad (empty: 0).
        friction_velocity: v_s of the smooth Coulomb term tanh(theta_d' / v_s), rad/s (> 0).
    """

    bandwidth: float = 20.0
    damping_ratio: float = 1.0
    coulomb0: tuple[float, ...] = ()
    viscous0: tuple[float, ...] = ()
    friction_velocity: float = 0.02


def friction_rows(st: np.ndarray, rows_, params: SecondOrderGainRule) -> None:
    """Fills a linear law's F_c0, F_v0 and v_s rows from its parameters (0 where none is stated)."""
    st[rows_.fc0] = params.coulomb0 if len(params.coulomb0) else 0.0
    st[rows_.fv0] = params.viscous0 if len(params.viscous0) else 0.0
    st[rows_.vs] = params.friction_velocity


@numba.njit(cache=True, nogil=True, inline="always")
def nominal_friction(theta_d_dot, fc0, fv0, vs, f0):
    """f0_i = F_c0,i tanh(theta_d'_i / v_s,i) + F_v0,i theta_d'_i: the nominal friction on the DESIRED velocity,
    shape (n,), N m (the laws that use the nominal model add it to its bias; ``vsc_robot.laws.robust_torque``
    says why the desired velocity is the safe choice with an estimated one: f0 depends on t only, so the
    estimate cannot make it peak or switch). A joint with no stated friction gets exactly 0, so a law's torque
    is then bit for bit the frictionless one."""
    for i in range(f0.shape[0]):
        acc = 0.0
        if fc0[i] != 0.0:
            acc += fc0[i] * math.tanh(theta_d_dot[i] / vs[i])
        if fv0[i] != 0.0:
            acc += fv0[i] * theta_d_dot[i]
        f0[i] = acc


def error_time_constant_of(bandwidth: float, damping_ratio: float) -> float:
    """The slowest time constant of e1'' + 2 zeta w e1' + w^2 e1 = 0, s: 1 / (w (zeta - sqrt(zeta^2 - 1))) for
    zeta >= 1 (the repeated pole w at zeta = 1), 1 / (w zeta) below."""
    z, w = damping_ratio, bandwidth
    return 1.0 / (w * (z - math.sqrt(z * z - 1.0)) if z >= 1.0 else w * z)


def linear_from_config(config, s, nominal, path, rules) -> SecondOrderGainRule:
    """The linear laws' ``from_config``: the gain rule of ``[controller]``'s bandwidth and damping_ratio, the
    nominal friction of ``[nominal]`` (compensated on the desired velocity) with the table's v_s."""
    c, nm, n = s.controller, s.nominal, nominal.n_joints

    def per_joint(v) -> tuple[float, ...]:
        return tuple(float(x) for x in v) if isinstance(v, tuple) else (float(v),) * n

    return SecondOrderGainRule(bandwidth=c.bandwidth, damping_ratio=c.damping_ratio,
                               coulomb0=per_joint(nm.coulomb_friction), viscous0=per_joint(nm.viscous_friction),
                               friction_velocity=float(config.friction_velocity))


#: The linear laws' tables: v_s of their friction feed-forward (the same default as robust_torque's).
FRICTION_VELOCITY_DEFAULT = 0.02


def linear_accel_authority(s, params: SecondOrderGainRule, rules) -> np.ndarray:
    """The error acceleration a linear law can command in the region of interest, rad/s^2, shape (n,):
    omega_n^2 c_z + 2 zeta omega_n (c_s + m c_z)."""
    c = s.controller
    m = np.asarray(c.surface_slope, float)
    w, z = params.bandwidth, params.damping_ratio
    return w * w * c.region_cz + 2.0 * z * w * (c.region_cs + m * c.region_cz)


def linear_error_time_constant(s) -> float:
    """e1'' + 2 zeta w e1' + w^2 e1 = 0: the slowest pole's time constant, s (:func:`error_time_constant_of`)."""
    return error_time_constant_of(s.controller.bandwidth, s.controller.damping_ratio)


def linear_repeated_pole(s) -> bool:
    """The linear law's error dynamics have a repeated pole (zeta = 1)."""
    return abs(s.controller.damping_ratio - 1.0) < 1e-12


@numba.njit(cache=True, nogil=True, inline="always")
def mass_times_plus(h0, w, base, tau_max, tau):
    """tau_i = sat[-L_i, L_i](base_i + [H0 w]_i) (H0 symmetric: its upper triangle read both ways).

    Returns True if any joint was clamped.
    """
    n = tau.shape[0]
    clamped = False
    for i in range(n):
        acc = base[i]
        for j in range(n):
            acc += (h0[i, j] if i <= j else h0[j, i]) * w[j]
        lim = tau_max[i]
        if acc > lim:
            acc, clamped = lim, True
        elif acc < -lim:
            acc, clamped = -lim, True
        tau[i] = acc
    return clamped
