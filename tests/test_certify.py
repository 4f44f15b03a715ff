"""Real arms at their rated payload (issue 22): the datasheet's nominal model, the robust law's design and
certificate, ``vsc-robot certify``, and the certified composition tracking the UR5 (0-5 kg) and the
Panda (0-3 kg) under the realistic plant.

Independent references: the mismatch bound is checked on fresh samples against Pinocchio models of
plants drawn inside the stated bounds (extremes included), which the design never sees; the rotor
inertia against the closed form H0 + diag(a); tracking and effort-limit time on the MuJoCo plant.
Each design ingredient's test was broken once by removing the ingredient (see each docstring).
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pinocchio as pin
import pytest

from vsc_robot import build, cli, design, paths, scenario, testbed, tuning
from vsc_robot.certify import falsify, robust_certificate
from vsc_robot.errors import ScenarioError
from vsc_robot.laws import robust_torque
from vsc_robot.metrics import compute
from vsc_robot.nominal import NominalModel, forest_term_views
from vsc_robot.run import simulate_setup
from vsc_robot.scenario import per_joint
from vsc_robot.scenario_nominal import nominal_model

ARMS = {"ur5_realistic": (0.0, 5.0), "panda_realistic": (0.0, 3.0)}


@pytest.fixture(scope="module")
def designs():
    out = {}
    for name in ARMS:
        s = scenario.load(name)
        out[name] = (s, design.robust_torque_design(s, nominal_model(s), paths.from_spec(s.path)))
    return out


# --------------------------------------------------------------------------------------- the nominal model


def test_new_nominal_fields_default_to_the_thesis_nominal_model():
    s = scenario.load("ur5")
    assert s.nominal.armature == 0.0 and s.nominal.coulomb_friction == 0.0 and s.nominal.viscous_friction == 0.0
    assert not nominal_model(s).model.armature.any()


def test_the_nominal_rotor_inertia_adds_diag_a_to_h0_and_survives_the_batch_forest():
    s = scenario.load("ur5_realistic")
    a = np.asarray(per_joint(s.nominal.armature, 6))
    with_a, without = nominal_model(s), nominal_model(dataclasses.replace(s, nominal=dataclasses.replace(
        s.nominal, armature=0.0)))
    q = np.array([0.3, -1.2, 1.0, -0.5, 0.4, 0.2])
    np.testing.assert_allclose(with_a.mass_matrix(q) - without.mass_matrix(q), np.diag(a), atol=1e-12)
    forest = forest_term_views([with_a, without])
    forest.update(np.concatenate([q, q]), np.zeros(12))
    np.testing.assert_allclose(np.diag(forest.h0)[:6] - np.diag(forest.h0)[6:], a, atol=1e-12)


def test_the_designers_view_keeps_the_datasheet_and_hides_the_plant():
    s = scenario.load("ur5_realistic")
    v = testbed.designer_view(s)
    assert v.nominal == s.nominal  # the datasheet's values and bounds pass
    assert v.plant.armature == 0.0 and v.plant.coulomb_friction == 0.0 and v.plant.joint_damping == 0.0
    assert v.plant.payload == s.nominal.payload and v.plant.link_mass_error == 0.0


def test_the_shipped_plants_lie_inside_their_stated_bounds():
    for name in ARMS:
        s = scenario.load(name)
        n = len(s.path.q0_deg)
        nm, p = s.nominal, s.plant
        lo, hi = ARMS[name]
        assert (nm.payload_min, nm.payload_max) == (lo, hi) and lo <= p.payload <= hi
        for true, nom, unc in ((p.armature, nm.armature, nm.armature_uncertainty),
                               (p.coulomb_friction, nm.coulomb_friction, nm.coulomb_friction_uncertainty),
                               (p.joint_damping, nm.viscous_friction, nm.viscous_friction_uncertainty)):
            assert np.all(np.abs(np.subtract(per_joint(true, n), per_joint(nom, n))) <= np.asarray(per_joint(unc, n)))
        assert np.all(np.abs(per_joint(p.link_mass_error, n)) <= np.asarray(per_joint(nm.link_mass_uncertainty, n)))


def test_bad_nominal_bounds_are_one_line_errors_naming_the_field():
    with pytest.raises(ScenarioError, match="nominal.armature_uncertainty: must be >= 0"):
        scenario.load("ur5_realistic", {"nominal.armature_uncertainty": -0.1})
    with pytest.raises(ScenarioError, match="nominal.link_mass_uncertainty: must be in"):
        scenario.load("ur5_realistic", {"nominal.link_mass_uncertainty": 1.5})
    with pytest.raises(ScenarioError, match="controller.robust_torque.cz: must be > 0"):
        scenario.load("ur5_realistic", {"controller.robust_torque.cz": [0.1, 0.0, 0.1, 0.1, 0.1, 0.1]})


# --------------------------------------------------------------------------------------- the design's claims


@pytest.mark.parametrize("name", list(ARMS))
def test_the_design_certifies_the_rated_interval_and_every_torque_fits(designs, name):
    s, d = designs[name]
    assert d.feasible, d.reasons
    assert d.payload_range == ARMS[name]
    assert np.all(d.torque_needed <= d.torque_limit) and np.all(d.torque_worst <= d.torque_limit)
    assert np.all(d.gain > d.mismatch) and np.all(d.boundary_layer <= np.asarray(d.region[1]))
    np.testing.assert_allclose(d.boundary_layer, d.gain / d.loop_gain)
    assert d.payload_best == pytest.approx(0.5 * sum(ARMS[name]))  # the payload term is affine: the middle


@pytest.mark.parametrize("name", list(ARMS))
def test_the_mismatch_bound_holds_for_plants_drawn_inside_the_bounds(designs, name):
    """Fresh region points and plants (payload, rotor inertia, link masses, friction inside the stated
    bounds, half at the extremes), each a Pinocchio model of the plant's own MJCF: |Delta_i| <= bound."""
    s, d = designs[name]
    nom = nominal_model(s)
    path = paths.from_spec(s.path)
    n, nm, c = nom.n_joints, s.nominal, s.controller
    rt = robust_torque.table(s)  # the law's [controller.robust_torque] table
    lam, ki, zl = np.asarray(c.surface_slope), rt.integral_gain, rt.integral_limit
    cz, cs = np.asarray(d.region[0]), np.asarray(d.region[1])
    a0, da = np.array(per_joint(nm.armature, n)), np.array(per_joint(nm.armature_uncertainty, n))
    fc0, dfc = np.array(per_joint(nm.coulomb_friction, n)), np.array(per_joint(nm.coulomb_friction_uncertainty, n))
    fv0, dfv = np.array(per_joint(nm.viscous_friction, n)), np.array(per_joint(nm.viscous_friction_uncertainty, n))
    dm = np.array(per_joint(nm.link_mass_uncertainty, n))
    rng = np.random.default_rng(7)
    worst = np.zeros(n)
    dn = nom.model.createData()
    for trial in range(6):
        m = (nm.payload_min, nm.payload_max)[trial % 2] if trial < 4 else rng.uniform(nm.payload_min, nm.payload_max)
        st = dataclasses.replace(s, plant=dataclasses.replace(
            s.plant, payload=float(m), armature=tuple(a0 + da * rng.choice([-1, 1], n)),
            link_mass_error=tuple(dm * rng.choice([-1, 1], n)), coulomb_friction=0.0, joint_damping=0.0))
        true = NominalModel(build.plant_xml(st)).model
        assert true.armature.any()  # the plant's rotor inertia, read from its MJCF
        dt = true.createData()
        fc, fv = fc0 + dfc * rng.uniform(-1, 1, n), np.maximum(fv0 + dfv * rng.uniform(-1, 1, n), 0.0)
        for _ in range(60):
            th, thd, thdd = (x[0] for x in path(np.array([rng.uniform(0, path.t_span)])))
            e1p, sv, iz = rng.uniform(-1, 1, n) * cz, rng.uniform(-1, 1, n) * cs, rng.uniform(-1, 1, n) * zl
            q, qd_r = th + e1p, thd - lam * e1p - iz
            qdd_r = thdd - lam * (sv - lam * e1p - iz) - ki * e1p
            qd = qd_r + sv
            f0 = fv0 * thd + fc0 * np.tanh(thd / rt.friction_velocity)
            f = fv * qd + fc * np.where(np.abs(qd) > 1e-9, np.sign(qd), rng.uniform(-1, 1, n))
            delta = (pin.rnea(nom.model, dn, q, qd_r, qdd_r) - pin.rnea(true, dt, q, qd_r, qdd_r) + f0 - f + fv * sv
                     - pin.computeCoriolisMatrix(true, dt, q, qd_r) @ sv)
            worst = np.maximum(worst, np.abs(delta))
    assert np.all(worst <= d.mismatch), worst / d.mismatch


def test_certify_refuses_an_interval_well_beyond_rated_naming_the_joint_and_the_headroom():
    """[0, 8] kg on the UR5: refused for joint 2's effort limit alone (178.7 N m needed, 28.7 N m missing).
    Breaking check: with the effort-limit condition removed from the design, [0, 8] kg is certified."""
    cert = robust_certificate(scenario.load("ur5_realistic"), (0.0, 8.0))
    assert not cert["certified"]
    assert cert["reasons"] and all(r.startswith("joint 2: worst-case torque") and
                                   "exceeds its effort limit 150 N m by" in r for r in cert["reasons"]), cert["reasons"]
    assert cert["binding"]["joint"] == 2 and cert["binding"]["condition"] == "effort_limit"
    wider = robust_certificate(scenario.load("panda_realistic"), (0.0, 4.0))  # the Panda beyond its 3 kg
    assert not wider["certified"] and any("joint 5: worst-case torque" in r for r in wider["reasons"])


def test_the_rotor_inertia_in_the_nominal_model_is_what_lets_the_ur5_wrist_certify():
    """Without nominal.armature (and its bound widened to cover the plant's), the wrists' mismatch and
    boundary layer grow past the region: certify refuses (breaking check: the design with the rotor
    inertia removed from H0 certifies nothing more)."""
    s = scenario.load("ur5_realistic")
    a = per_joint(s.nominal.armature, 6)
    no_rotor = dataclasses.replace(s, nominal=dataclasses.replace(s.nominal, armature=0.0, armature_uncertainty=tuple(
        1.2 * x for x in a)))
    cert = robust_certificate(no_rotor, (0.0, 5.0))
    assert not cert["certified"] and any("region" in r or "boundary layer" in r or "error bound" in r
                                         for r in cert["reasons"])


def test_certify_cli_writes_its_outputs_and_bad_input_writes_nothing(tmp_path, capsys):
    code = cli.main(["certify", "ur5_realistic", "--no-search", "--no-thesis", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0 and "robust_torque" in out and "[0, 5] kg" in out
    d = tmp_path / "certify_ur5_realistic"
    cert = json.loads((d / "certificate.json").read_text())
    assert cert["certified"] and cert["laws"][0]["binding"]["condition"] in ("effort_limit", "region_s", "region_e1")
    assert (d / "certificate.png").stat().st_size > 10_000
    for bad in ("5", "5:1", "a:b", "-1:2"):
        code = cli.main(["certify", "ur5_realistic", "--payload", bad, "--out", str(tmp_path / "x")])
        err = capsys.readouterr().err
        assert code == 2 and err.startswith("vsc-robot: error: --payload:") and err.count("\n") == 1
    assert not (tmp_path / "x").exists() or not any((tmp_path / "x").iterdir())
    code = cli.main(["certify", "ur5_realistic", "--payload", "0:8", "--no-search", "--no-thesis", "--out",
                     str(tmp_path)])
    assert code == 1 and "refused: joint 2: worst-case torque" in capsys.readouterr().out


# --------------------------------------------------------------------------------------- closed loop


def _run(name: str, payload: float, **overrides):
    s = scenario.load(name, {"plant.payload": payload, **overrides})
    setup = build.build(s)
    traj = simulate_setup(setup)
    m = compute(traj, s)
    lim = np.asarray(s.plant.torque_limit)
    frac = (np.abs(traj.tau) >= lim * (1 - 1e-12)).mean(axis=0)
    return np.asarray(m["ultimate_tracking_error"]), frac, setup


@pytest.mark.slow
@pytest.mark.parametrize("name", list(ARMS))
def test_the_certified_composition_tracks_at_the_lightest_middle_and_rated_payload(name):
    lo, hi = ARMS[name]
    for m in (lo, 0.5 * (lo + hi), hi):
        err, frac, setup = _run(name, m)
        assert setup.scenario.sim.duration >= 5.0 and not setup.controller.reads_true_state
        assert np.all(err <= 0.010), (m, err)
        assert np.all(frac <= 0.01), (m, frac)


@pytest.mark.slow
def test_the_friction_compensation_is_needed_on_the_ur5():
    """The same design with the law's nominal friction removed (coulomb0 = viscous0 = 0): wrist 3's error
    grows past the 10 mrad of the issue (24 mrad measured; with the compensation every joint is within 2 mrad)."""
    s = scenario.load("ur5_realistic", {"plant.payload": 5.0})
    setup = build.build(s)
    law = setup.controller.law
    from vsc_robot.laws import robust_torque
    law.st[robust_torque.ROWS.fc0] = 0.0
    law.st[robust_torque.ROWS.fv0] = 0.0
    m = compute(simulate_setup(setup), s)
    assert max(m["ultimate_tracking_error"]) > 0.010, m["ultimate_tracking_error"]


@pytest.mark.slow
@pytest.mark.parametrize("law", ["computed_torque", "pd_gravity"])
def test_the_linear_laws_compensate_the_nominal_friction_on_the_desired_velocity(law):
    """Computed torque and PD + gravity on ur5_realistic (1.5 kg, 0.1 rad start): with the datasheet's friction fed
    forward every joint stays within 10 mrad over [2.5, 5] s; with the law's F_c0 and F_v0 rows zeroed
    in the built controller the same run is 50 mrad off (the plant's 6 / 4 / 1.5 N m of Coulomb friction)."""
    import importlib

    rows_ = importlib.import_module(f"vsc_robot.laws.{law}").ROWS
    s = scenario.load("ur5_realistic", {"controller.law": law, "plant.payload": 1.5})
    errs = []
    for compensated in (True, False):
        setup = build.build(s)
        if not compensated:
            setup.controller.law.st[rows_.fc0] = 0.0
            setup.controller.law.st[rows_.fv0] = 0.0
        errs.append(np.asarray(compute(simulate_setup(setup), s)["tracking_error_max"]))  # over [2.5, 5] s
    assert np.all(errs[0] <= 0.010), errs[0]
    assert errs[1].max() > 3.0 * errs[0].max(), errs


@pytest.mark.slow
def test_without_the_rotor_inertia_in_the_nominal_model_the_wrist_tracks_worse():
    """The certified gains with nominal.armature = 0 (H0 short of the wrist's rotor inertia, ~100x its link's):
    wrist 3's ultimate error grows 2.6x (1.7 -> 4.4 mrad, measured); the design-level test above is the one
    that refuses the certificate."""
    s = scenario.load("ur5_realistic")
    d = tuning.robust_design(s, nominal_model(s), paths.from_spec(s.path))
    with_rotor, _, _ = _run("ur5_realistic", 5.0)
    without, _, _ = _run("ur5_realistic", 5.0, **{"nominal.armature": 0.0, "controller.robust_torque.gain": d.gain.tolist(),
                                                 "controller.robust_torque.boundary_layer": d.boundary_layer.tolist()})
    assert without[5] > 2.0 * with_rotor[5], (without, with_rotor)


@pytest.mark.slow
def test_the_falsification_finds_no_violation_inside_the_certified_interval():
    s = scenario.load("ur5_realistic")
    cert = robust_certificate(s, (0.0, 5.0))
    f = falsify(s, cert)
    assert f["inside"]["runs"] >= 15 and f["inside"]["violations"] == 0
    assert f["inside"]["worst"]["ratio"] < 1.0
    assert f["inside"]["max_limit_fraction"] <= 0.01
