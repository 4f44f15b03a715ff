"""The parts' stated tuning rules: pure functions of the nominal model, the path and the design ranges.

A part whose parameters the scenario leaves empty (0 or ``[]``) gets them here, by one rule each,
from what a designer knows before the robot runs: the nominal model, the payload range the design
covers, the desired path, the region of interest and the law's own gains. None of them reads the
judged conditions (true payload, sensor noise other than the Kalman filter's R, delay, lag): a
benchmark that varies those keeps every tuned parameter (tested).

=====================  ============================================================================
part                   rule
=====================  ============================================================================
``finite_difference``  f_c = 1 / (2 pi eps): the high-gain observer's bandwidth (Hz)
``eso``                omega0 = sqrt(alpha2) / eps: the high-gain observer's pole scale (rad/s)
``levant``             L_i = (1 + margin) A_i (A: the error-acceleration bound below)
``kalman``             sigma_a,i = A_i; R = noise_std^2 + quantization^2 / 12 (the sensor's datasheet)
``super_twisting``     Levant's k1 = 1.5 sqrt(C), k2 = 1.1 C, C from the payload perturbation's slope
``pd_gravity``         Kp = H0_ii(theta_d(0)) omega_n^2, Kd = 2 zeta omega_n H0_ii (in the law module)
``computed_torque``    Kp = omega_n^2, Kd = 2 zeta omega_n (in the law module)
=====================  ============================================================================

The error-acceleration bound A_i: what |e1_i''| = |q_i'' - theta_d_i''| can reach in the region of
interest |sigma| <= c_s, |e1| <= c_z under the law, plus the payload perturbation z* (the torque
mismatch between the arm at the ends of the payload range and the nominal model, H0^-1 (tau_m -
tau_0), along the path; :func:`vsc_robot.laws.super_twisting.payload_perturbation`):

    oh1994            A_i = m_i (c_s + m_i c_z) + Sb_max_i + 2 max |z*_i|
    super_twisting    A_i = m_i (c_s + m_i c_z) + k1_i sqrt(c_s) + 2 max |z*_i|
    pd_gravity,
    computed_torque   A_i = omega_n^2 c_z + 2 zeta omega_n (c_s + m_i c_z) + 2 max |z*_i|
    robust_torque     A_i = Lambda_i (c_s,i + Lambda_i c_z,i) + k_I c_z,i + phi_i w_v + 2 max |z*_i|
                      (its own region; k_i / H_ii,min = phi_i w_v, the design's robust acceleration)
"""

from __future__ import annotations

import math

import numpy as np

from vsc_robot.laws import super_twisting

_PERTURBATIONS: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def payload_perturbation(s, nominal, path) -> tuple[np.ndarray, np.ndarray]:
    """(max |z*_i|, rad/s^2; max |dz*_i/dt|, rad/s^3) over the design's payload range (memoized)."""
    from vsc_robot.scenario_nominal import design_inputs, nominal_model

    key = design_inputs(s)
    if key not in _PERTURBATIONS:
        ends = [nominal_model(s, payload=m) for m in (s.nominal.payload_min, s.nominal.payload_max)]
        _PERTURBATIONS[key] = super_twisting.payload_perturbation(nominal, ends, path, path.t_span)
    return _PERTURBATIONS[key]


_ROBUST_DESIGNS: dict[tuple, object] = {}


def robust_design(s, nominal, path):
    """:func:`vsc_robot.design.robust_torque_design`, memoized on what it reads (it is pure)."""
    from vsc_robot import design as design_mod
    from vsc_robot.scenario_nominal import design_inputs

    c = s.controller
    e = s.estimator  # the design reads only the estimator's lag (vsc_robot.design.loop_delay)
    key = (design_inputs(s), s.plant.torque_limit, s.control_dt, s.sensor.delay, s.actuator.time_constant,
           (e.kind, e.eps, e.alpha1, e.alpha2),
           c.projection_cz, c.projection_cs, c.rt_cz, c.rt_cs, c.rt_integral_gain, c.rt_integral_limit, c.rt_friction_velocity,
           c.rt_loop_bandwidth, c.rt_margin)
    if key not in _ROBUST_DESIGNS:
        if len(_ROBUST_DESIGNS) >= 16:
            _ROBUST_DESIGNS.pop(next(iter(_ROBUST_DESIGNS)))
        _ROBUST_DESIGNS[key] = design_mod.robust_torque_design(s, nominal, path)
    return _ROBUST_DESIGNS[key]


def rt_region(s, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(c_z, c_s) per joint of the robust_torque law: ``rt_cz`` / ``rt_cs``, else projection_cz / projection_cs."""
    c = s.controller
    cz = np.asarray(c.rt_cz, float) if c.rt_cz else np.full(n, c.projection_cz)
    cs = np.asarray(c.rt_cs, float) if c.rt_cs else np.full(n, c.projection_cs)
    return cz, cs


def super_twisting_params(s, nominal, path) -> super_twisting.SuperTwistingParams:
    """The super-twisting gains: the scenario's ``st_k1``/``st_k2`` where given, else the rule."""
    c = s.controller
    _, slope = payload_perturbation(s, nominal, path)
    tuned = super_twisting.tune(slope, c.surface_slope, region_cs=c.region_cs, reaching_time=c.st_reaching_time,
                                margin=c.st_margin, projection_cz=_projection(s, c.projection_cz),
                                projection_cs=_projection(s, c.projection_cs))
    k1 = c.st_k1 or tuned.k1
    k2 = c.st_k2 or tuned.k2
    return super_twisting.SuperTwistingParams(surface_slope=tuple(c.surface_slope), k1=tuple(np.broadcast_to(
        np.asarray(k1, float), (len(c.surface_slope),))), k2=tuple(np.broadcast_to(np.asarray(k2, float),
                                                                                     (len(c.surface_slope),))),
        projection_cz=tuned.projection_cz, projection_cs=tuned.projection_cs)


def _projection(s, bound: float) -> float:
    return bound if s.controller.nominal_projection == "radial" else math.inf


def error_accel_bound(s, nominal, path, design=None) -> np.ndarray:
    """A_i, rad/s^2, shape (n,): the error-acceleration bound of the module docstring for the scenario's law.

    ``design`` is the oh1994 law's design numbers (:func:`vsc_robot.build.scenario_design`); the other
    laws need none.
    """
    c = s.controller
    size, _ = payload_perturbation(s, nominal, path)
    m = np.asarray(c.surface_slope, float)
    cs, cz = c.region_cs, c.region_cz
    if c.law == "oh1994":
        if design is None:
            raise ValueError("error_accel_bound: the oh1994 law's bound needs its design (build.scenario_design)")
        authority = m * (cs + m * cz) + np.asarray(design.sat_b_max, float)
    elif c.law == "robust_torque":
        d = robust_design(s, nominal, path)
        cz, cs = rt_region(s, len(m))
        authority = m * (cs + m * cz) + c.rt_integral_gain * cz + d.boundary_layer * d.loop_bandwidth
    elif c.law == "super_twisting":
        authority = m * (cs + m * cz) + np.asarray(super_twisting_params(s, nominal, path).k1, float) * math.sqrt(cs)
    else:
        w, z = c.bandwidth, c.damping_ratio
        authority = w * w * cz + 2.0 * z * w * (cs + m * cz)
    return authority + 2.0 * size
