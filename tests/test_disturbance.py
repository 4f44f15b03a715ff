"""The mid-run torque pulse: applied on the plant only, when and as large as the scenario says, batched as alone."""

from __future__ import annotations

import numpy as np
import pytest

from vsc_robot import build, scenario
from vsc_robot.errors import ScenarioError
from vsc_robot.run import simulate_batch_setups, simulate_scenario

# A 1 kHz loop, so that over the pulse's first control period the controller's torque is the undisturbed run's
# (it was computed at t_k, before the pulse): the velocity change over that period is the pulse's alone.
H = 1e-3
PULSE = {"disturbance.torque": [20.0, -5.0], "disturbance.start": 0.1, "disturbance.duration": 0.02}


def _scenario(**over):
    # On the path (no initial error), so that what the pulse leaves stands out.
    return scenario.load("oh1994_two_link", {"sim.duration": 0.2, "sim.window": [0.1, 0.2], "initial.e0": [0.0] * 4,
                                             "controller.control_dt": H, **over})


def test_the_pulse_moves_the_plant_by_its_impulse_and_the_controller_sees_only_its_effect():
    calm, hit = simulate_scenario(_scenario()), simulate_scenario(_scenario(**PULSE))
    k = round(0.1 / H)
    # Before the pulse: the same run, bit for bit; at t_k the controller has the same input and gives the same torque.
    np.testing.assert_array_equal(hit.q[:k + 1], calm.q[:k + 1])
    np.testing.assert_array_equal(hit.q_meas[:k + 1], calm.q_meas[:k + 1])
    np.testing.assert_array_equal(hit.tau_cmd[:k + 1], calm.tau_cmd[:k + 1])
    # Over [t_k, t_k + h]: delta qd = H(q)^-1 tau_dist h (the plant's own mass matrix, the closed form), to O(h).
    from vsc_robot.plant import Plant

    plant = Plant(build.plant_xml(_scenario()))
    want = np.linalg.solve(plant.mass_matrix(calm.q[k]), np.array(PULSE["disturbance.torque"])) * H
    np.testing.assert_allclose(hit.qd[k + 1] - calm.qd[k + 1], want, rtol=0.02)
    # The logged torque is the actuators' (the pulse is beside them, not in tau), and the controller reacts to the
    # pulse's effect only after it has moved the joints.
    np.testing.assert_array_equal(hit.tau[:k], calm.tau[:k])
    assert np.abs(hit.tau_cmd[k + 2:] - calm.tau_cmd[k + 2:]).max() > 1.0
    # What it leaves: millirads of deviation from the undisturbed run, all of it after the pulse began.
    dev = np.abs(hit.q - calm.q).max(axis=1)
    assert dev.max() > 1e-3 and int(np.argmax(dev)) > k


def test_a_batch_applies_each_runs_own_pulse_bit_for_bit_as_alone():
    scen = [_scenario(), _scenario(**PULSE), _scenario(**{**PULSE, "disturbance.start": 0.15})]
    batch = build.build_batch([build.build(s) for s in scen])
    for s, traj in zip(scen, simulate_batch_setups(batch)):
        np.testing.assert_array_equal(traj.q, simulate_scenario(s).q)


def test_no_pulse_without_a_duration_or_a_torque_and_the_fields_are_checked():
    calm = simulate_scenario(_scenario())
    for over in ({"disturbance.torque": 5.0}, {"disturbance.duration": 0.05, "disturbance.start": 0.1}):
        np.testing.assert_array_equal(simulate_scenario(_scenario(**over)).q, calm.q)
    for field, value in (("disturbance.start", -1.0), ("disturbance.duration", -0.1)):
        with pytest.raises(ScenarioError, match=rf"^{field}: must be >= 0 s"):
            _scenario(**{field: value})
    with pytest.raises(ScenarioError, match=r"^disturbance\.torque: must be one value or a list of 2"):
        build.build(_scenario(**{"disturbance.torque": [1.0, 2.0, 3.0]}))
