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
    from vsc_robot.laws.robust_torque import table
    from vsc_robot.kinds import estimator_module
    from vsc_robot.scenario_nominal import design_inputs

    c = s.controller
    # The design reads the estimator only through its lag (vsc_robot.design.loop_delay).
    key = (design_inputs(s), s.plant.torque_limit, s.control_dt, s.sensor.delay, s.actuator.time_constant,
           estimator_module(s.estimator.kind).lag(s), c.projection_cz, c.projection_cs, table(s))
    if key not in _ROBUST_DESIGNS:
        if len(_ROBUST_DESIGNS) >= 16:
            _ROBUST_DESIGNS.pop(next(iter(_ROBUST_DESIGNS)))
        _ROBUST_DESIGNS[key] = design_mod.robust_torque_design(s, nominal, path)
    return _ROBUST_DESIGNS[key]


_DESIGNS: dict[tuple, object] = {}  # design_inputs -> Design: a sweep over eps or the true payload designs once
_DESIGNS_MAX = 16


def computed_design(s, nominal, path):
    """:func:`vsc_robot.design.design_for_scenario` (the thesis law's synthesis), memoized on
    :func:`vsc_robot.scenario_nominal.design_inputs` (it is pure)."""
    from vsc_robot import design as design_mod  # lazily: scipy's optimizers are imported only for a design
    from vsc_robot.scenario_nominal import design_inputs

    key = design_inputs(s)
    if key not in _DESIGNS:
        if len(_DESIGNS) >= _DESIGNS_MAX:
            _DESIGNS.pop(next(iter(_DESIGNS)))
        _DESIGNS[key] = design_mod.design_for_scenario(s, nominal, path)
    return _DESIGNS[key]


def error_accel_bound(s, nominal, path, law) -> np.ndarray:
    """A_i, rad/s^2, shape (n,): the error-acceleration bound of the module docstring for the scenario's law.

    The law's part says what it can command (its module's ``accel_authority``, from its typed parameters
    ``law``); the payload perturbation is added here, the same for every law.
    """
    from vsc_robot.kinds import law_module

    size, _ = payload_perturbation(s, nominal, path)
    rules = Rules(s, nominal, path, law)
    return law_module(s.controller.law).accel_authority(s, law, rules) + 2.0 * size


class Rules:
    """What a part's ``from_config`` may ask while it applies its stated rule: the designs and bounds above,
    for one scenario, its nominal model and its path (the part modules sit below this module: they are handed
    it and never import it).

    Attributes:
        s: The scenario.
        nominal: Its nominal model.
        path: Its desired path.
        law: The law's typed parameters (an estimator's rule reads them; None while the law itself is built).
    """

    def __init__(self, s, nominal, path, law=None):
        self.s, self.nominal, self.path, self.law = s, nominal, path, law

    def payload_perturbation(self) -> tuple[np.ndarray, np.ndarray]:
        """(max |z*_i|, max |dz*_i/dt|): :func:`payload_perturbation`."""
        return payload_perturbation(self.s, self.nominal, self.path)

    def error_accel_bound(self) -> np.ndarray:
        """A_i under the scenario's law (its parameters :attr:`law`), rad/s^2: :func:`error_accel_bound`."""
        if self.law is None:
            raise ValueError("Rules.error_accel_bound: the law's parameters are not known yet (an estimator's rule "
                             "reads them; build the law first)")
        return error_accel_bound(self.s, self.nominal, self.path, self.law)

    def robust_design(self):
        """:func:`vsc_robot.design.robust_torque_design`, memoized (:func:`robust_design`)."""
        return robust_design(self.s, self.nominal, self.path)

    def thesis_design(self):
        """:func:`vsc_robot.design.design_for_scenario`, memoized (:func:`computed_design`)."""
        return computed_design(self.s, self.nominal, self.path)
