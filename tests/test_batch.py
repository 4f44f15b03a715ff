"""Lockstep batches: R runs in one MuJoCo model, each with its own Pinocchio Data, give each run exactly
the trajectory it gets alone, fail alone, and are planned sensibly.

The reference is always the single-run path (``simulate_setup`` / ``run``) on the same
scenario, which the other test files check against closed-form dynamics and the thesis.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pinocchio as pin
import pytest

from vsc_robot import models, scenario, sweep
from vsc_robot.build import batch_key, build, build_batch
from vsc_robot.errors import ScenarioError, SimulationDiverged
from vsc_robot.nominal import NominalModel, _term_views, forest_term_views
from vsc_robot.plant import BatchPlant, Plant
from vsc_robot.run import run, run_batch, simulate_batch_setups, simulate_setup
from vsc_robot.scenario_nominal import nominal_model
from vsc_robot.trajectory import Trajectory

TWO_LINK = scenario.SCENARIO_DIR / "oh1994_two_link.toml"
SHORT = {"sim.duration": 0.3, "sim.window": [0.1, 0.3]}

# Runs that differ in everything a batch keeps per run.
VARIANTS = [
    {"plant.payload": 0.0},  # massless payload: the case appendModel does not reproduce by itself
    {"plant.payload": 1.2, "estimator.eps": 0.0025},
    {"plant.payload": 0.6, "controller.oh1994.switching": "sat", "controller.oh1994.mu": 0.05, "initial.e_hat0": "matched"},
    {"plant.payload": 0.9, "plant.joint_damping": 0.3, "nominal.payload": 0.3},
    {"plant.payload": 1.2, "plant.torque_limit": [60.0, 25.0]},
    {"plant.payload": 1.2, "sensor.noise_std": 2e-4, "sensor.quantization": 1e-4, "seed": 3},
]


def _load(overrides: dict, base=TWO_LINK) -> scenario.Scenario:
    return scenario.load(base, {**SHORT, **overrides})


def _assert_same(a: Trajectory, b: Trajectory) -> None:
    xa, xb = a.arrays(), b.arrays()
    assert list(xa) == list(xb) and dict(a.info) == dict(b.info)
    for f in xa:
        np.testing.assert_array_equal(xa[f], xb[f], err_msg=f)


def test_batch_trajectories_equal_single_runs_bit_for_bit():
    scenarios = [_load(v) for v in VARIANTS]
    outcomes = simulate_batch_setups(build_batch([build(s) for s in scenarios]))
    alone = [simulate_setup(build(s)) for s in scenarios]
    for v, got, ref in zip(VARIANTS, outcomes, alone):
        assert isinstance(got, Trajectory), (v, got)
        _assert_same(got, ref)
    # The variants really differ (the batch is not one run copied R times).
    assert len({float(np.abs(t.tau).max()) for t in alone}) == len(VARIANTS)


@pytest.mark.parametrize("arm", ["ur5", "panda"])
def test_batch_of_n_dof_arms_equals_single_runs(arm):
    base = scenario.SCENARIO_DIR / f"{arm}.toml"
    scenarios = [scenario.load(base, {"sim.duration": 0.1, "sim.window": [0.0, 0.1], "plant.payload": p})
                 for p in (0.3, 0.7)]
    outcomes = simulate_batch_setups(build_batch([build(s) for s in scenarios]))
    for s, got in zip(scenarios, outcomes):
        _assert_same(got, simulate_setup(build(s)))


def test_batch_plant_steps_each_arm_like_its_own_model():
    xml_args = [dict(payload=0.0), dict(payload=1.2, joint_damping=0.5), dict(payload=0.4, torque_limit=(5.0, 2.0))]
    singles = [Plant(models.compose("two_link", **a)) for a in xml_args]
    batch = BatchPlant(models.compose_batch([models.compose_root("two_link", **a) for a in xml_args]), 3)
    rng = np.random.default_rng(0)
    q0, qd0 = rng.normal(size=(3, 2)), rng.normal(size=(3, 2))
    batch.reset(q0, qd0)
    for r, p in enumerate(singles):
        p.reset(q0[r], qd0[r])
    for _ in range(500):
        tau = rng.normal(scale=20.0, size=(3, 2))
        batch.ctrl[:] = tau
        batch.advance()
        for r, p in enumerate(singles):
            p.step(tau[r])
    for r, p in enumerate(singles):
        np.testing.assert_array_equal(batch.qpos[r], p.qpos)
        np.testing.assert_array_equal(batch.qvel[r], p.qvel)
    assert batch.simulator_warnings() == ""


def test_forest_terms_are_the_arms_terms_on_the_diagonal_blocks():
    payloads = [0.0, 0.6, 0.0, 1.2]
    noms = [NominalModel(models.compose("two_link", m)) for m in payloads]
    forest = forest_term_views(noms)
    rng = np.random.default_rng(1)
    q, qd = rng.normal(size=8), rng.normal(size=8)
    forest.update(q, qd)
    for r, nom in enumerate(noms):
        blk = slice(2 * r, 2 * r + 2)
        one = nom.term_views()
        one.update(q[blk].copy(), qd[blk].copy())
        assert np.triu(forest.h0[blk, blk]).tobytes() == np.triu(one.h0).tobytes()
        assert forest.nle[blk].tobytes() == one.nle.tobytes()
        assert forest.g0[blk].tobytes() == one.g0.tobytes()
    full = np.triu(forest.h0) + np.triu(forest.h0, 1).T
    off = full - np.kron(np.eye(4), np.ones((2, 2))) * full
    assert np.all(off == 0.0)  # the trees do not couple


@pytest.mark.parametrize("name", ["oh1994_two_link", "panda", "ur5_realistic"])
def test_the_loops_nominal_terms_are_computeAllTerms_bit_for_bit(name):
    """crba (world convention) + rnea + g0 from the momentum matrix, or one computeAllTerms + g0 from its momentum
    matrix: the stored results' computeAllTerms values, sign of zero included, alone and in a forest of three
    arms; the default crba and computeGeneralizedGravity are not (the comparison can tell)."""
    nom = nominal_model(scenario.load(name))
    model, data = nom.model, nom.model.createData()
    one, forest = nom.term_views(), forest_term_views([nom] * 3)
    other = _term_views(model, one_call=len(one.calls) == 2)  # the other way for one arm: the same bits
    assert len(other.calls) != len(one.calls)
    n = nom.n_joints
    rng = np.random.default_rng(3)
    points = [np.zeros(n)] + [rng.uniform(-3, 3, n) for _ in range(40)] + \
        [np.round(rng.uniform(-2, 2, n)) * np.pi / 2 for _ in range(10)]
    differs = 0
    for q in points:
        v = rng.uniform(-3, 3, n)
        pin.computeAllTerms(model, data, q, v)
        want = (np.triu(data.M).tobytes(), data.nle.tobytes(), data.g.tobytes())
        for views in (one, other):
            views.update(q, v)
            assert (np.triu(views.h0).tobytes(), views.nle.tobytes(), views.g0.tobytes()) == want
        forest.update(np.tile(q, 3), np.tile(v, 3))
        for r in range(3):
            b = slice(r * n, (r + 1) * n)
            assert (np.triu(forest.h0[b, b]).tobytes(), forest.nle[b].tobytes(), forest.g0[b].tobytes()) == want
        differs += pin.computeGeneralizedGravity(model, data, q).tobytes() != want[2]
    assert differs > 0  # the other algorithms' last bits differ: a wrong formula would be noticed


def test_diverging_run_fails_alone_with_the_reason_it_gets_alone():
    scenarios = [_load({}), _load({"sim.max_abs_velocity": 0.01}), _load({"estimator.eps": 0.01})]
    outcomes = simulate_batch_setups(build_batch([build(s) for s in scenarios]))
    with pytest.raises(SimulationDiverged) as alone:
        simulate_setup(build(scenarios[1]))
    assert isinstance(outcomes[1], SimulationDiverged) and str(outcomes[1]) == str(alone.value)
    assert "max_abs_velocity" in str(outcomes[1])
    for i in (0, 2):  # the others never noticed
        _assert_same(outcomes[i], simulate_setup(build(scenarios[i])))


def test_run_batch_writes_what_run_writes(tmp_path):
    scenarios = [_load({"plant.payload": 0.4}), _load({"plant.payload": 0.4, "sim.max_abs_velocity": 0.01}),
                 _load({"plant.payload": 1.0})]
    names = ["a", "b", "c"]
    results = run_batch(scenarios, tmp_path / "batch", names, record=False)
    assert [r.status for r in results] == ["ok", "failed", "ok"]
    for s, name, res in zip(scenarios, names, results):
        ref = run(s, tmp_path / "single", name=name, record=False)
        assert res.status == ref.status and res.reason == ref.reason and res.metrics == ref.metrics
        got_files = sorted(p.name for p in (tmp_path / "batch" / name).iterdir())
        assert got_files == sorted(p.name for p in (tmp_path / "single" / name).iterdir())
        for f in got_files:
            if f.endswith(".json"):
                assert json.loads((tmp_path / "batch" / name / f).read_text()) == \
                    json.loads((tmp_path / "single" / name / f).read_text()), f
        if res.status == "ok":
            _assert_same(Trajectory.load(tmp_path / "batch" / name / "trajectory.npz"),
                         Trajectory.load(tmp_path / "single" / name / "trajectory.npz"))


def test_run_batch_falls_back_to_single_runs_when_runs_cannot_share_a_model(tmp_path):
    # Different physics steps cannot share one MuJoCo model: build_batch refuses, run_batch runs each alone.
    scenarios = [_load({}), _load({"plant.physics_dt": 5e-5, "controller.control_dt": 1e-4})]
    with pytest.raises(ValueError, match="batch keys"):
        build_batch([build(s) for s in scenarios])
    results = run_batch(scenarios, tmp_path, ["a", "b"], record=False)
    for s, name, res in zip(scenarios, ["a", "b"], results):
        assert res.status == "ok"
        _assert_same(Trajectory.load(tmp_path / name / "trajectory.npz"), simulate_setup(build(s)))


def test_run_batch_reports_a_scenario_that_does_not_build(tmp_path):
    good = _load({})
    bad = dataclasses.replace(good, plant=dataclasses.replace(good.plant, model="no_such_arm"))
    results = run_batch([good, bad, good], tmp_path, ["a", "b", "c"], record=False)
    assert [r.status for r in results] == ["ok", "failed", "ok"]
    assert "no_such_arm" in results[1].reason and results[1].directory is None
    assert not (tmp_path / "b").exists()


def _planned(overrides_list):
    return [sweep.PlannedRun(f"r{i}", {}, _load(o)) for i, o in enumerate(overrides_list)]


def test_plan_batches_groups_by_key_splits_for_workers_and_caps_size():
    runs = _planned([{"plant.payload": 0.1 * i} for i in range(10)] + [{"sim.duration": 0.2, "sim.window": [0.1, 0.2]}] * 2)
    assert len({batch_key(t.scenario) for t in runs}) == 2
    batches = sweep.plan_batches(runs, workers=2, max_batch=8)
    assert sorted(t.name for b in batches for t in b) == sorted(t.name for t in runs)  # each run once
    for b in batches:
        assert len({batch_key(t.scenario) for t in b}) == 1
    sizes = sorted(len(b) for b in batches)
    assert sizes == [1, 1, 5, 5]  # 10 runs over 2 workers; the 2 short runs also one per worker
    assert max(len(b) for b in sweep.plan_batches(runs, workers=1, max_batch=3)) == 3
    assert all(len(b) == 1 for b in sweep.plan_batches(runs, workers=2, max_batch=1))


def test_sweep_batched_and_unbatched_give_the_same_table(tmp_path):
    grid = [("plant.payload", [0.0, 1.2]), ("estimator.eps", [0.01, 0.005])]
    kw = dict(grid=grid, overrides=SHORT, parallel=1, record=False, progress=False)
    batched = sweep.sweep(TWO_LINK, out_root=tmp_path / "b", name="s", batch=4, **kw)
    alone = sweep.sweep(TWO_LINK, out_root=tmp_path / "a", name="s", batch=1, **kw)
    assert batched.n_failed == alone.n_failed == 0
    assert (tmp_path / "b" / "sweeps" / "s" / "summary.csv").read_text() == (tmp_path / "a" / "sweeps" / "s" / "summary.csv").read_text()


@pytest.mark.parametrize("value", [0, -1, 1.5, True, 1000])
def test_bad_batch_size_names_the_flag_and_range(tmp_path, value):
    with pytest.raises(ScenarioError, match=r"--batch: must be an integer in \[1, 256\]"):
        sweep.sweep(TWO_LINK, grid=[("plant.payload", [0.0])], overrides=SHORT, out_root=tmp_path, batch=value,
                    parallel=1, record=False, progress=False)


def test_batch_table_key_is_validated():
    with pytest.raises(ScenarioError, match=r"sweep.batch: must be an integer in \[1, 256\]"):
        sweep.parse_sweep_table({"grid": {"plant.payload": [0.0]}, "batch": "eight"})
    assert sweep.parse_sweep_table({"grid": {"plant.payload": [0.0]}, "batch": 3}).batch == 3


def test_loop_steps_mujoco_in_c_exactly_as_the_bindings_do(monkeypatch):
    """The compiled loop calls MuJoCo's C mj_step through its address (vsc_robot.plant.c_step); with the
    address withheld it steps the plant from Python. Both give the same trajectories bit for bit, for a
    single run, a batch and a user's Python controller, and the C path is the one taken here."""
    from vsc_robot import plant as plant_mod
    from vsc_robot.build import build_rig
    from vsc_robot.simulate import simulate

    s = _load({"plant.payload": 0.6, "sensor.noise_std": 2e-4, "seed": 2})
    assert build(s).plant.c_step() is not None  # the address is found: the C path is what runs by default
    scenarios = [_load(v) for v in VARIANTS[:3]]

    def user_run():
        rig = build_rig(s)
        return simulate(rig.plant, lambda t, q: -50.0 * (q - rig.ref[0, 0]), q0=rig.q0, qd0=rig.qd0,
                        duration=s.sim.duration, control_dt=s.control_dt, sensor=rig.sensor, ref=rig.ref)

    in_c = (simulate_setup(build(s)), simulate_batch_setups(build_batch([build(x) for x in scenarios])), user_run())
    monkeypatch.setattr(plant_mod.Plant, "c_step", lambda self: None)
    monkeypatch.setattr(plant_mod.BatchPlant, "c_step", lambda self: None)
    from_python = (simulate_setup(build(s)), simulate_batch_setups(build_batch([build(x) for x in scenarios])),
                   user_run())
    _assert_same(in_c[0], from_python[0])
    for a, b in zip(in_c[1], from_python[1]):
        _assert_same(a, b)
    _assert_same(in_c[2], from_python[2])
    assert np.abs(in_c[2].q - in_c[2].q[0]).max() > 1e-3  # the arm moved: the steps were taken


def test_batch_larger_than_one_pinocchio_group_equals_single_runs():
    """Nine runs: a Pinocchio model of 8 arms and one arm alone (controller.ARMS_PER_MODEL); every run's
    trajectory is still the one it gets alone, bit for bit."""
    from vsc_robot.controller import ARMS_PER_MODEL

    loads = [0.15 * i for i in range(ARMS_PER_MODEL + 1)]
    scenarios = [_load({"plant.payload": p, "sim.duration": 0.05, "sim.window": [0.0, 0.05]}) for p in loads]
    batch = build_batch([build(s) for s in scenarios])
    assert [len(views.q) for views in batch.controller.nominal_terms.groups] == [2 * ARMS_PER_MODEL, 2]
    for got, s in zip(simulate_batch_setups(batch), scenarios):
        _assert_same(got, simulate_setup(build(s)))


def test_loop_table_refuses_an_array_it_would_misread():
    from vsc_robot import jit

    with pytest.raises(ValueError, match="address table"):
        jit.table_row(np.zeros((4, 3))[:, ::2])  # strided rows
    with pytest.raises(ValueError, match="address table"):
        jit.table_row(np.zeros(3, dtype=np.float32))
    assert jit.table_row(np.asfortranarray(np.zeros((6, 6)))[1:3, 1:3])[jit.LD] == 6  # a block of a column-major matrix
