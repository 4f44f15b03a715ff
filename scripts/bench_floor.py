"""The floors the loop's benchmarks compare against: what MuJoCo and Pinocchio cost on their own.

Imported by scripts/bench.py and scripts/bench_batch.py (run alone, it prints both floors of a scenario):

* **single-run floor** = MuJoCo's C rollout (``mujoco.rollout``: the same physics steps, the run's own
  torque sequence, no Python per step) + the nominal terms of one arm per step;
* **batched floor** per run-step = one ``mj_step`` of R arms in one model, per arm + the nominal terms of
  one arm per step.

The nominal terms are the ones the laws need (H0, C0 v + g0, g0 at the evaluation point) by Pinocchio's
cheapest algorithms for them: ``crba`` + ``nonLinearEffects`` + ``computeGeneralizedGravity``, timed
"without a Python call per term" as the cheaper of (a) per-arm calls and (b) one call of each over a model
of 8 copies of the arm (the binding's cost shared by 8 arms), per arm. The loop itself uses one
``computeAllTerms`` per arm and step (the same terms in one Python call, see :func:`terms_us`).

    python scripts/bench_floor.py [--scenario NAME] [--batch R]
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np
import pinocchio as pin
from mujoco import rollout

FOREST_ARMS = 8


def _best(fn, n: int, repeats: int) -> float:
    """Best of ``repeats`` of fn() (which does n units), us per unit."""
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) / n * 1e6)
    return min(out)


def rollout_us(xml: str, q0: np.ndarray, qd0: np.ndarray, ctrl: np.ndarray, repeats: int = 5) -> float:
    """us per physics step of MuJoCo's C rollout of ``ctrl`` (shape (steps, nu)) from (q0, qd0), best of ``repeats``."""
    once = rollout_timer(xml, q0, qd0, ctrl)
    return min(once() for _ in range(repeats))


def rollout_timer(xml: str, q0: np.ndarray, qd0: np.ndarray, ctrl: np.ndarray):
    """A callable timing one C rollout of ``ctrl`` (shape (steps, nu)) from (q0, qd0): us per physics step
    (outputs preallocated; the rollout object is kept open, so call it from one thread)."""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    d.qpos[:] = q0
    d.qvel[:] = qd0
    mujoco.mj_forward(m, d)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    x0 = np.zeros((1, mujoco.mj_stateSize(m, spec)))
    mujoco.mj_getState(m, d, x0[0], spec)
    control = np.ascontiguousarray(ctrl, dtype=float)[None]
    steps = control.shape[1]
    state = np.zeros((1, steps, x0.shape[1]))
    sensordata = np.zeros((1, steps, m.nsensordata))
    r = rollout.Rollout(nthread=0)

    def once() -> float:
        t0 = time.perf_counter()
        r.rollout(m, d, x0, control, state=state, sensordata=sensordata)
        return (time.perf_counter() - t0) / steps * 1e6
    once()
    return once


def batched_step_us(xml: str, n_runs: int, n_steps: int = 5000, repeats: int = 5) -> float:
    """us per arm of one bare ``mj_step`` of the R-arm batch model ``xml`` (zero torque, from rest)."""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)

    def once():
        for _ in range(n_steps):
            mujoco.mj_step(m, d)
    once()
    return _best(once, n_steps * n_runs, repeats)


def _forest(model: "pin.Model", copies: int) -> "pin.Model":
    forest = pin.Model()
    for r in range(copies):
        tree = pin.Model(model)
        for j in range(1, tree.njoints):
            tree.names[j] = f"r{r}/{tree.names[j]}"
        for frame in tree.frames:
            if frame.name != "universe":
                frame.name = f"r{r}/{frame.name}"
        forest = pin.appendModel(forest, tree, 0, pin.SE3.Identity())
    forest.gravity = model.gravity
    return forest


def terms_us(model: "pin.Model", n_calls: int = 5000, repeats: int = 5, seed: int = 0) -> dict[str, float]:
    """Best of ``repeats`` of :func:`terms_timer`, per figure."""
    once = terms_timer(model, n_calls, seed)
    runs = [once() for _ in range(repeats)]
    return {key: min(r[key] for r in runs) for key in runs[0]}


def terms_timer(model: "pin.Model", n_calls: int = 5000, seed: int = 0):
    """A callable timing once the figures of :func:`terms_us`."""
    """Pinocchio's cost of one arm's nominal terms per step, us: ``once()`` returns

    Returns:
        ``floor``: crba + nonLinearEffects + computeGeneralizedGravity per arm, the cheaper of per-arm calls
        (``per_arm_calls``) and one call each over 8 copies of the arm (``forest_8``); ``all_terms_call``:
        one ``computeAllTerms`` call per arm (what the loop does: one Python call instead of three).
    """
    rng = np.random.default_rng(seed)
    q, v = rng.uniform(-1, 1, model.nq), rng.uniform(-1, 1, model.nv)
    data = model.createData()

    def three():
        for _ in range(n_calls):
            pin.crba(model, data, q)
            pin.nonLinearEffects(model, data, q, v)
            pin.computeGeneralizedGravity(model, data, q)

    def one():
        for _ in range(n_calls):
            pin.computeAllTerms(model, data, q, v)
    forest = _forest(model, FOREST_ARMS)
    fdata = forest.createData()
    fq, fv = np.tile(q, FOREST_ARMS), np.tile(v, FOREST_ARMS)
    n_f = max(1, n_calls // FOREST_ARMS)

    def three_forest():
        for _ in range(n_f):
            pin.crba(forest, fdata, fq)
            pin.nonLinearEffects(forest, fdata, fq, fv)
            pin.computeGeneralizedGravity(forest, fdata, fq)
    three(), one(), three_forest()

    def once() -> dict[str, float]:
        per_arm = _best(three, n_calls, 1)
        forest_8 = _best(three_forest, n_f * FOREST_ARMS, 1)
        return {"floor": min(per_arm, forest_8), "per_arm_calls": per_arm, "forest_8": forest_8,
                "all_terms_call": _best(one, n_calls, 1)}
    return once


def main() -> None:
    from vsc_robot import scenario
    from vsc_robot.build import build, plant_xml

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="oh1994_two_link")
    args = ap.parse_args()
    s = scenario.load(args.scenario, {"sim.duration": 1.0})
    setup = build(s)
    n = setup.controller.n_joints
    steps = len(setup.controller.ref)
    ctrl = np.zeros((steps, n))
    t = terms_us(setup.controller.nominal.model)
    r = rollout_us(plant_xml(s), setup.q0, setup.qd0, ctrl)
    print(f"{s.name}: C rollout {r:.2f} us/step; nominal terms {t['floor']:.2f} us/arm-step (per-arm calls "
          f"{t['per_arm_calls']:.2f}, forest of 8 {t['forest_8']:.2f}; one computeAllTerms call {t['all_terms_call']:.2f}); "
          f"single-run floor {r + t['floor']:.2f} us/step")


if __name__ == "__main__":
    main()
