"""A dm_env environment over a scenario: the closed loop with the controller taken out.

The agent (any policy, or a controller of :mod:`vsc_robot.controller` driven from outside) stands
where the controller stands in :func:`vsc_robot.simulate.simulate`. Per control step k (period h,
t_k = k h), ``step(tau_cmd_k)`` does what the loop does after the controller returns:

    ctrl      = actuator(tau_cmd_k)                 (slew limit; MuJoCo adds its limits and lag)
    plant     : n_substeps physics steps with ctrl held (zero-order hold)  -> q(t_{k+1})
    q_meas    = sensor(q(t_{k+1}))                  (vsc_robot.sensor: delay, bias, noise, quantization)
    reward    = -||q(t_{k+1}) - theta_d(t_{k+1})||^2,  discount 1.0

with the same kernels, the same noise draw and the same divergence guard, so an episode driven by
a controller is :func:`~vsc_robot.simulate.simulate` with that controller, step for step and bit
for bit (``tests/test_env.py``). Like dm_control's ``Environment.step``, the environment only
orchestrates: the physics is the plant's (:mod:`vsc_robot.plant`, the only module importing
``mujoco``), the measurement the sensor's.

The observation holds what a position-feedback controller may read: the measured positions, the
time and the desired path. It never holds a velocity of the arm (``theta_d_dot`` is the path's).
"""

from __future__ import annotations

from pathlib import Path

import dm_env
import numpy as np
from dm_env import specs

from vsc_robot import build as build_mod
from vsc_robot import scenario as scenario_mod
from vsc_robot import sensor as sensor_mod
from vsc_robot.errors import ScenarioError, SimulationDiverged
from vsc_robot.scenario import Scenario
from vsc_robot.simulate import (LOG, _record, actuator_block, checked_torque, divergence_reason, n_control_steps,
                                substeps)

#: The observation's arrays: name -> (description, unit). No velocity of the arm among them.
OBSERVATION_INFO: dict[str, tuple[str, str]] = {
    "q_meas": ("measured joint angles (the scenario's sensor)", "rad"),
    "t": ("time t_k = k h", "s"),
    "theta_d": ("desired angle theta_d(t_k)", "rad"),
    "theta_d_dot": ("desired velocity theta_d'(t_k) (the path's, not the arm's)", "rad/s"),
    "theta_d_ddot": ("desired acceleration theta_d''(t_k)", "rad/s^2"),
}


class TrackingEnv(dm_env.Environment):
    """The scenario's tracking task as a ``dm_env.Environment`` (module docstring: the step written out).

    Episode: ``reset()`` puts the plant at the scenario's initial state (q0 = theta_d(0) + e1(0),
    qd0 = theta_d'(0) + e2(0)) and returns a FIRST step observed at t_0 = 0. Each ``step(tau_cmd)``
    holds the torque over one control period and returns the step observed at t_{k+1}, with reward
    -||theta(t_{k+1}) - theta_d(t_{k+1})||^2 (rad^2, the TRUE angles at the END of the period just
    simulated) and discount 1.0; the return sum_k r_k is about -(1/h) int ||e1||^2 dt, so compare returns
    at equal h. The step reaching the horizon t_N = N h, N = floor(T / h)
    (T = ``sim.duration``: the last control instant of :func:`~vsc_robot.simulate.simulate`), is
    LAST, with discount 1.0 (a time limit, not a terminal state). ``step`` after LAST, or on a fresh
    environment, starts a new episode and returns its FIRST step (the dm_env convention; the
    action is ignored). Every episode replays the scenario's noise draw (``seed``): the same
    actions give the same episode; to vary the noise, vary ``seed``.

    Observation (dict of float64 arrays, fresh each step): ``q_meas`` (n,) rad, ``t`` () s,
    ``theta_d`` (n,) rad, ``theta_d_dot`` (n,) rad/s, ``theta_d_ddot`` (n,) rad/s^2
    (:data:`OBSERVATION_INFO`). No velocity of the arm: an agent estimates it, as the thesis'
    observer does. The true state is :meth:`physics_state`, for evaluation only.

    Action: the commanded torque ``tau_cmd`` (n,), N m, float64. With ``plant.torque_limit`` L the
    spec is a ``BoundedArray`` [-L, L]; an action beyond it is accepted and clamped by the drive
    (MuJoCo ``ctrlrange``), exactly as the loop lets the plant clamp a controller's command. Without
    limits the spec is an unbounded ``Array``: a ``BoundedArray`` with infinite bounds would be
    valid too, but its ``generate_value()`` (what ``dm_env.test_utils`` and many agents use for a
    dummy action) is its minimum, -inf, which no plant can apply. An action of the wrong shape or
    with a non-finite entry raises :class:`~vsc_robot.errors.ControllerError` and nothing is
    applied: the episode stays where it was.

    Divergence: a state leaving the scenario's sane range (|qdot_i| > ``sim.max_abs_velocity`` or
    non-finite, the loop's guard) raises :class:`~vsc_robot.errors.SimulationDiverged` with the
    loop's message (same instant, same words); the next ``step`` starts a new episode. It is an
    error rather than a LAST step because the reward is negative: an episode that ends early when
    the arm flies off would pay the agent for making it fly off.

    Args:
        scenario: A :class:`~vsc_robot.scenario.Scenario`, or a TOML path or a name in ``scenarios/``.
        overrides: Dotted field name -> value (``{"sim.duration": 0.05}``), applied before validation
            like ``--set``; for a file or name only.

    Raises:
        ScenarioError: invalid scenario or overrides, or a horizon shorter than one control period.

    Examples:
        Drive the environment with a PD + gravity law on the measured positions (the velocity is a
        backward difference of ``q_meas``: the observation has none)::

            import numpy as np
            from vsc_robot.scenario_nominal import nominal_model
            from vsc_robot.env import TrackingEnv

            env = TrackingEnv("oh1994_two_link", overrides={"sim.duration": 0.5, "controller.control_dt": 1e-3})
            gravity = nominal_model(env.scenario).gravity
            h = env.control_dt
            ts = env.reset()
            q_prev, ret = ts.observation["q_meas"], 0.0
            while not ts.last():
                o = ts.observation
                qd_fd = (o["q_meas"] - q_prev) / h
                q_prev = o["q_meas"]
                tau = gravity(o["q_meas"]) + 400.0 * (o["theta_d"] - o["q_meas"]) + 40.0 * (o["theta_d_dot"] - qd_fd)
                ts = env.step(tau)
                ret += ts.reward
            print(f"return {ret:.4f} rad^2 over {env.n_steps} steps; final |e| = "
                  f"{np.abs(env.physics_state()['q'] - ts.observation['theta_d']).max():.2e} rad")

        Any controller of the protocol (``reset(t0, q_meas0)``, ``__call__(t, q_meas)``) drives it the
        same way, the built-in one included: ``build.build(env.scenario).controller``.
    """

    def __init__(self, scenario: Scenario | str | Path, *, overrides: dict | None = None):
        if isinstance(scenario, Scenario):
            if overrides:
                raise ScenarioError("TrackingEnv: overrides apply to a scenario file or name; pass the Scenario "
                                    "already overridden (or its path)")
            s = scenario
        else:
            s = scenario_mod.load(scenario, overrides)
        h = s.control_dt
        n_steps = n_control_steps(s.sim.duration, h)
        if n_steps < 2:
            raise ScenarioError(f"sim.duration = {s.sim.duration:g} s: an environment needs at least one control "
                                f"period (>= the control period {h:g} s)")
        # The plant, sensor, path table and initial state of `vsc-robot run`, and no controller: the agent is
        # the controller, so no law's design is synthesised here (build_rig, not build).
        rig = build_mod.build_rig(s)
        self._scenario = s
        self._plant = rig.plant
        self._sensor: sensor_mod.Sensor = rig.sensor
        self._ref = rig.ref  # (n_steps, 3, n): theta_d, theta_d', theta_d'' at t_k
        self._q0, self._qd0 = rig.q0.copy(), rig.qd0.copy()
        n = self._plant.n_joints
        self._n = n
        self._h = float(h)
        self._n_ctrl = n_steps  # control instants t_0..t_N of the loop
        self._n_sub = substeps(h, self._plant.dt)
        self._advance = self._plant.stepper(self._n_sub)
        self._slew = s.actuator.slew_limit or None  # as vsc_robot.run passes it to the loop
        self._act = actuator_block(n, h, self._slew)
        self._vmax = float(s.sim.max_abs_velocity)
        # The loop's per-step record, kept so that the actuator block runs through the loop's own kernel.
        self._log = np.empty((len(LOG), self._n_ctrl, n))
        self._q_meas = np.zeros(n)
        self._tau_cmd = np.zeros(n)
        self._no_signals = np.zeros((0, n))
        self._k = 0  # control step of the plant's state (and of the last observation)
        self._reset_next_step = True  # fresh, after LAST or after a divergence: the next step() resets
        limit = np.asarray(s.plant.torque_limit, float)
        if limit.size:
            self._action_spec = specs.BoundedArray((n,), np.float64, -limit, limit, name="tau_cmd")
        else:
            self._action_spec = specs.Array((n,), np.float64, name="tau_cmd")
        vec = (n,)
        self._observation_spec = {
            "q_meas": specs.Array(vec, np.float64, name="q_meas"),
            "t": specs.Array((), np.float64, name="t"),
            "theta_d": specs.Array(vec, np.float64, name="theta_d"),
            "theta_d_dot": specs.Array(vec, np.float64, name="theta_d_dot"),
            "theta_d_ddot": specs.Array(vec, np.float64, name="theta_d_ddot"),
        }

    # ------------------------------------------------------------------------------- properties
    @property
    def scenario(self) -> Scenario:
        """The scenario (frozen)."""
        return self._scenario

    @property
    def n_joints(self) -> int:
        """n."""
        return self._n

    @property
    def control_dt(self) -> float:
        """Control period h, s (one ``step``)."""
        return self._h

    @property
    def n_steps(self) -> int:
        """Actions per episode, N = floor(T / h): the LAST step is observed at t_N = N h."""
        return self._n_ctrl - 1

    # ------------------------------------------------------------------------------- dm_env API
    def reset(self) -> dm_env.TimeStep:
        """Starts an episode at the scenario's initial state; the FIRST step, observed at t_0 = 0.

        Raises:
            SimulationDiverged: the initial state already breaks ``sim.max_abs_velocity``.
        """
        self._reset_next_step = True
        self._k = 0
        self._plant.reset(self._q0, self._qd0)
        self._act[:] = actuator_block(self._n, self._h, self._slew)
        self._sensor.history[:] = 0.0
        sensor_mod.measure(0, self._plant.qpos, self._sensor.st, self._sensor.noise, self._sensor.history,
                           self._q_meas)
        self._check(0)
        self._reset_next_step = False
        return dm_env.restart(self._observation(0))

    def step(self, action) -> dm_env.TimeStep:
        """Holds ``action`` (tau_cmd, shape (n,), N m) over one control period; the step observed at t_{k+1}.

        Raises:
            ControllerError: the action has the wrong shape or a non-finite entry (nothing applied).
            SimulationDiverged: the state at t_{k+1} breaks ``sim.max_abs_velocity`` (the loop's message).
        """
        if self._reset_next_step:
            return self.reset()
        k = self._k
        t = k * self._h
        self._tau_cmd[:] = self._checked_action(action, t)
        p = self._plant
        # The loop's record kernel: logs step k and passes tau_cmd through the actuator block into ctrl.
        if not _record(k, p.qpos, p.qvel, self._q_meas, self._tau_cmd, p.tau_applied, self._no_signals,
                       self._no_signals, self._no_signals, self._act, p.ctrl, self._log, self._vmax):
            self._reset_next_step = True  # unreachable after _check and _checked_action: the loop's own guard
            raise SimulationDiverged(divergence_reason(k, t, p.qvel, self._tau_cmd, self._vmax))
        self._advance()
        k += 1
        self._k = k
        sensor_mod.measure(k, p.qpos, self._sensor.st, self._sensor.noise, self._sensor.history, self._q_meas)
        self._check(k)
        e1 = p.qpos - self._ref[k, 0]
        reward = -float(np.dot(e1, e1))
        observation = self._observation(k)
        if k == self._n_ctrl - 1:
            self._reset_next_step = True
            return dm_env.truncation(reward, observation)
        return dm_env.transition(reward, observation)

    def observation_spec(self) -> dict[str, specs.Array]:
        """``q_meas``, ``t``, ``theta_d``, ``theta_d_dot``, ``theta_d_ddot`` (:data:`OBSERVATION_INFO`)."""
        return dict(self._observation_spec)

    def action_spec(self) -> specs.Array:
        """tau_cmd, shape (n,), N m: ``BoundedArray`` [-L, L] with ``plant.torque_limit`` L, else ``Array``."""
        return self._action_spec

    # ------------------------------------------------------------------------------- evaluation only
    def physics_state(self) -> dict[str, np.ndarray | float]:
        """The simulator's TRUE state, for evaluation only; a controller must not read it.

        Returns:
            Copies: ``t`` (s), ``q`` (n,) rad, ``qd`` (n,) rad/s, and ``tau_applied`` (n,) N m, the torque
            the actuators applied over the last physics step (after limits and lag; 0 after reset).
        """
        p = self._plant
        return {"t": self._k * self._h, "q": p.qpos.copy(), "qd": p.qvel.copy(),
                "tau_applied": p.tau_applied.copy()}

    # ------------------------------------------------------------------------------- helpers
    def _observation(self, k: int) -> dict[str, np.ndarray]:
        # Copies: an agent that stores observations must not see them change under it.
        r = self._ref[k]
        return {"q_meas": self._q_meas.copy(), "t": np.asarray(k * self._h, dtype=np.float64),
                "theta_d": r[0].copy(), "theta_d_dot": r[1].copy(), "theta_d_ddot": r[2].copy()}

    def _check(self, k: int) -> None:
        """The loop's guard (|qdot| <= vmax, finite) on the state at t_k; raises SimulationDiverged."""
        qvel = self._plant.qvel
        if not (np.abs(qvel) <= self._vmax).all():  # NaN fails the comparison, as in the loop's kernel
            self._reset_next_step = True
            raise SimulationDiverged(divergence_reason(k, k * self._h, qvel, self._tau_cmd, self._vmax))

    def _checked_action(self, action, t: float) -> np.ndarray:
        """The action as a float64 vector of shape (n,), or a ControllerError naming what is wrong."""
        return checked_torque(action, self._n, t, "TrackingEnv.step: action", "TrackingEnv.step: non-finite action")
