"""The dm_env environment (vsc_robot.env): dm_env's own contract tests, and the claim that an episode
driven by a controller is vsc_robot.simulate.simulate with that controller, bit for bit.

Short horizons (50 control periods of 1 ms, 10 physics steps each) keep every test well under a second.
"""

from __future__ import annotations

import inspect
import re
import textwrap

import dm_env
import numpy as np
import pytest
from absl.testing import absltest
from dm_env import specs, test_utils

from vsc_robot import build, scenario
from vsc_robot.env import OBSERVATION_INFO, TrackingEnv
from vsc_robot.errors import ControllerError, ScenarioError, SimulationDiverged
from vsc_robot.run import simulate_setup
from vsc_robot.simulate import simulate

H = 1e-3  # s, control period
SHORT = {"sim.duration": 0.05, "controller.control_dt": H}
LIMITS = [60.0, 25.0]  # N m; the PD below asks for more at the start, so the drive clamps
#: Every mechanism between the action and the observation switched on: limits, slew, lag, friction,
#: damping, rotor inertia, and a sensor with delay, bias, noise and quantization.
REALISTIC = {**SHORT, "plant.torque_limit": LIMITS, "actuator.slew_limit": 8000.0, "actuator.time_constant": 2e-3,
             "plant.coulomb_friction": 0.2, "plant.joint_damping": 0.05, "plant.armature": 0.01,
             "sensor.noise_std": 2e-4, "sensor.quantization": 5e-5, "sensor.delay": 2e-3,
             "sensor.bias": [0.01, -0.005], "seed": 7}


def _scenario(extra: dict | None = None) -> scenario.Scenario:
    return scenario.load("oh1994_two_link", {**SHORT, **(extra or {})})


class PdGravity:
    """tau = g0(q_meas) + Kp (theta_d - q_meas) + Kd (theta_d' - (q_meas - q_meas_prev) / h): a protocol
    controller on the measured positions only (its velocity is a backward difference)."""

    def __init__(self, setup: build.Setup, kp: float = 900.0, kd: float = 60.0):
        self.gravity, self.ref, self.h = setup.nominal.gravity, setup.controller.ref, setup.scenario.control_dt
        self.kp, self.kd = kp, kd
        self.q_prev = np.zeros(setup.plant.n_joints)

    def reset(self, t0: float, q_meas0: np.ndarray) -> None:
        self.q_prev = q_meas0.copy()

    def __call__(self, t: float, q_meas: np.ndarray) -> np.ndarray:
        k = int(round(t / self.h))
        qd_fd = (q_meas - self.q_prev) / self.h
        self.q_prev = q_meas.copy()
        return self.gravity(q_meas) + self.kp * (self.ref[k, 0] - q_meas) + self.kd * (self.ref[k, 1] - qd_fd)


def _drive(env: TrackingEnv, controller):
    """One episode with ``controller`` choosing the actions: per observed step (TimeStep, action, true state)."""
    ts = env.reset()
    controller.reset(0.0, ts.observation["q_meas"].copy())
    steps = [(ts, None, env.physics_state())]
    while not ts.last():
        o = ts.observation
        action = np.array(controller(float(o["t"]), o["q_meas"].copy()))
        ts = env.step(action)
        steps.append((ts, action, env.physics_state()))
    return steps


# ------------------------------------------------------------------------------- dm_env's contract


class TestTrackingEnv(test_utils.EnvironmentTestMixin, absltest.TestCase):
    """dm_env's contract with torque limits (a BoundedArray action spec), past LAST into the next episode."""

    def make_object_under_test(self):
        return TrackingEnv(_scenario({"plant.torque_limit": LIMITS}))

    def make_action_sequence(self):
        # An episode is 50 actions: 60 cross its LAST step, so the mixin checks the auto-reset after it.
        for _ in range(60):
            yield self.make_action()


class TestTrackingEnvUnlimited(test_utils.EnvironmentTestMixin, absltest.TestCase):
    """dm_env's contract without torque limits (an unbounded Array action spec: generate_value() is zeros)."""

    def make_object_under_test(self):
        return TrackingEnv(_scenario())

    def make_action_sequence(self):
        for _ in range(60):
            yield self.make_action()


# ------------------------------------------------------------------------------- same as the loop


def _assert_env_equals_loop(env: TrackingEnv, setup_loop: build.Setup, ctrl_env, ctrl_loop):
    """One env episode driven by ctrl_env equals simulate() driven by ctrl_loop, every observed step."""
    s = setup_loop.scenario
    traj = simulate(setup_loop.plant, ctrl_loop, q0=setup_loop.q0, qd0=setup_loop.qd0, duration=s.sim.duration,
                    control_dt=s.control_dt, sensor=setup_loop.sensor, ref=setup_loop.controller.ref,
                    slew_limit=s.actuator.slew_limit or None, max_abs_velocity=s.sim.max_abs_velocity)
    steps = _drive(env, ctrl_env)
    assert len(steps) == len(traj.t) == env.n_steps + 1 == 51
    for k, (ts, action, true) in enumerate(steps):
        o = ts.observation
        assert ts.step_type == (dm_env.StepType.FIRST if k == 0 else
                                dm_env.StepType.LAST if k == env.n_steps else dm_env.StepType.MID)
        assert float(o["t"]) == traj.t[k] == true["t"]
        for name, expected in (("q_meas", traj.q_meas[k]), ("theta_d", traj.theta_d[k]),
                               ("theta_d_dot", traj.theta_d_dot[k]), ("theta_d_ddot", traj.theta_d_ddot[k])):
            np.testing.assert_array_equal(o[name], expected, err_msg=f"{name} at step {k}")
        np.testing.assert_array_equal(true["q"], traj.q[k], err_msg=f"q at step {k}")
        np.testing.assert_array_equal(true["qd"], traj.qd[k], err_msg=f"qd at step {k}")
        if k > 0:
            np.testing.assert_array_equal(action, traj.tau_cmd[k - 1], err_msg=f"tau_cmd at step {k - 1}")
            np.testing.assert_array_equal(true["tau_applied"], traj.tau[k - 1], err_msg=f"tau at step {k - 1}")
            e1 = traj.q[k] - traj.theta_d[k]
            assert ts.reward == pytest.approx(-np.sum(e1 ** 2), rel=1e-15, abs=0.0)
            assert ts.discount == 1.0
    return traj, steps


def test_episode_driven_by_a_protocol_controller_is_simulate_bit_for_bit():
    s = scenario.load("oh1994_two_link", REALISTIC)
    setup_env, setup_loop = build.build(s), build.build(s)
    env = TrackingEnv(s)
    traj, _ = _assert_env_equals_loop(env, setup_loop, PdGravity(setup_env), PdGravity(setup_loop))
    # The mechanisms the equality covers are active in this run (else it would prove nothing about them).
    step_cmd = np.abs(np.diff(traj.tau_cmd, axis=0))
    assert np.any(np.abs(traj.tau_cmd) > LIMITS), "the PD never exceeds the torque limit"
    assert np.any(np.abs(traj.tau) >= 0.99 * np.asarray(LIMITS)), "the drive never reaches its limit"
    assert step_cmd.max() > 8000.0 * H, "the slew limit never binds"
    assert np.any(traj.q_meas != traj.q), "the sensor is the identity"
    # A second episode replays the first (same noise draw, same initial state): bit for bit again.
    _assert_env_equals_loop(env, build.build(s), PdGravity(setup_env), PdGravity(build.build(s)))


def test_episode_driven_by_the_built_in_controller_is_vsc_robot_run():
    # The built-in composition (high-gain observer + oh1994) through its protocol form, against the loop's
    # compiled path: what `vsc-robot run` computes.
    s = scenario.load("oh1994_two_link", REALISTIC)
    traj = simulate_setup(build.build(s))
    setup_env = build.build(s)
    steps = _drive(TrackingEnv(s), setup_env.controller)
    for k, (ts, action, true) in enumerate(steps):
        np.testing.assert_array_equal(ts.observation["q_meas"], traj.q_meas[k])
        np.testing.assert_array_equal(true["q"], traj.q[k])
        if k > 0:
            np.testing.assert_array_equal(action, traj.tau_cmd[k - 1])


# ------------------------------------------------------------------------------- specs and observation


def test_action_spec_bounds_are_the_torque_limits_and_the_drive_clamps_beyond_them():
    env = TrackingEnv(_scenario({"plant.torque_limit": LIMITS}))
    spec = env.action_spec()
    assert isinstance(spec, specs.BoundedArray) and spec.shape == (2,) and spec.dtype == np.float64
    np.testing.assert_array_equal(spec.minimum, -np.asarray(LIMITS))
    np.testing.assert_array_equal(spec.maximum, LIMITS)
    env.reset()
    env.step(np.array([1e4, -1e4]))  # accepted, as the loop accepts a controller's command; the drive clamps
    np.testing.assert_array_equal(env.physics_state()["tau_applied"], [LIMITS[0], -LIMITS[1]])
    unlimited = TrackingEnv(_scenario()).action_spec()
    assert type(unlimited) is specs.Array and unlimited.shape == (2,)
    np.testing.assert_array_equal(unlimited.generate_value(), [0.0, 0.0])


def test_observation_holds_positions_time_and_path_but_no_velocity_of_the_arm():
    env = TrackingEnv(_scenario())
    assert set(env.observation_spec()) == set(OBSERVATION_INFO) == {"q_meas", "t", "theta_d", "theta_d_dot",
                                                                     "theta_d_ddot"}
    # Independent of the keys' names: two arms that differ only in their initial velocity look the same.
    moving = TrackingEnv(_scenario({"initial.e0": [0.2, 3.0, 0.0, -2.0]}))
    o_rest, o_moving = env.reset().observation, moving.reset().observation
    assert not np.array_equal(env.physics_state()["qd"], moving.physics_state()["qd"])
    for name in o_rest:
        np.testing.assert_array_equal(o_rest[name], o_moving[name], err_msg=name)


def test_observations_are_copies():
    env = TrackingEnv(_scenario())
    first = env.reset().observation
    kept = {k: v.copy() for k, v in first.items()}
    for _ in range(3):
        env.step(np.array([5.0, -5.0]))
    for name in kept:
        np.testing.assert_array_equal(first[name], kept[name], err_msg=name)


# ------------------------------------------------------------------------------- errors


@pytest.mark.parametrize("action, message", [
    (np.zeros(3), r"action of shape \(3,\) at t = 0\.0010 s; expected \(2,\)"),
    (np.array([0.0, np.nan]), r"non-finite action at t = 0\.0010 s \(joint 2: nan\)"),
    ("push", r"action of type str at t = 0\.0010 s"),
])
def test_a_bad_action_stops_with_a_named_error_and_applies_nothing(action, message):
    env = TrackingEnv(_scenario())
    env.reset()
    env.step(np.zeros(2))
    before = env.physics_state()
    with pytest.raises(ControllerError, match=message) as err:
        env.step(action)
    assert "\n" not in str(err.value) and "TrackingEnv.step" in str(err.value)
    after = env.physics_state()
    for name in before:
        np.testing.assert_array_equal(before[name], after[name], err_msg=name)
    assert env.step(np.zeros(2)).mid()  # the episode goes on


def test_divergence_stops_with_the_loops_message_and_the_next_step_starts_over():
    extra = {"sim.max_abs_velocity": 2.0}
    push = np.array([0.0, 300.0])  # N m on the light outer link: |qdot_2| passes 2 rad/s within a few ms

    def pusher(t, q_meas):
        return push

    s = _scenario(extra)
    setup = build.build(s)
    with pytest.raises(SimulationDiverged) as in_loop:
        simulate(setup.plant, pusher, q0=setup.q0, qd0=setup.qd0, duration=s.sim.duration, control_dt=s.control_dt,
                 max_abs_velocity=s.sim.max_abs_velocity)
    k_div = int(re.search(r"\(step (\d+)\)", str(in_loop.value)).group(1))
    env = TrackingEnv(s)
    env.reset()
    taken = 0
    with pytest.raises(SimulationDiverged) as in_env:
        for _ in range(env.n_steps):
            env.step(push)
            taken += 1
    assert str(in_env.value) == str(in_loop.value)
    assert "exceeds sim.max_abs_velocity = 2" in str(in_env.value)
    # The step that reaches the diverged state raises: no observation or reward of it reaches the agent.
    assert 1 < k_div < env.n_steps and taken == k_div - 1 and env.physics_state()["t"] == k_div * H
    assert env.step(push).first()


def test_scenario_by_name_with_overrides_and_its_errors():
    env = TrackingEnv("oh1994_two_link", overrides=SHORT)
    assert (env.n_steps, env.control_dt, env.n_joints) == (50, H, 2)
    with pytest.raises(ScenarioError, match="overrides apply to a scenario file or name"):
        TrackingEnv(_scenario(), overrides={"seed": 1})
    with pytest.raises(ScenarioError, match=r"sim\.duration = 0\.0005 s: an environment needs at least one control"):
        TrackingEnv(_scenario({"sim.duration": 5e-4}))
    with pytest.raises(ScenarioError, match="sim.duration"):
        TrackingEnv("oh1994_two_link", overrides={"sim.duration": -1.0})


def test_the_docstring_example_runs_and_tracks(capsys):
    doc = inspect.cleandoc(TrackingEnv.__doc__)
    block = doc.split("Examples:", 1)[1].split("::\n", 1)[1]
    code = textwrap.dedent(block.split("\n\n    Any controller", 1)[0])
    exec(compile(code, "TrackingEnv.__doc__", "exec"), {})
    out = capsys.readouterr().out
    final_error = float(re.search(r"final \|e\| = (\S+) rad", out).group(1))
    assert "over 500 steps" in out and final_error < 0.02  # the PD pulls the 0.2 rad initial error in


def test_the_environment_builds_the_rig_only_not_a_laws_design(monkeypatch):
    # The agent is the controller: constructing the environment must not synthesise the scenario's law
    # (24.7 s against 2.4 s on ur5_realistic when it did). Any design call now fails the construction.
    def no_design(*args, **kwargs):
        raise AssertionError("TrackingEnv synthesised a law's design")

    monkeypatch.setattr(build, "law_params", no_design)
    env = TrackingEnv(_scenario())
    ts = env.reset()
    assert ts.first() and env.n_joints == 2
