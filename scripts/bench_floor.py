"""The floors the loop's benchmarks compare against: what MuJoCo and Pinocchio cost on their own.

Imported by scripts/bench.py and scripts/bench_batch.py (run alone, it prints both floors of a scenario):

* **single-run floor** = MuJoCo's C rollout (``mujoco.rollout``: the same physics steps, the run's own
  torque sequence, no Python per step) + the nominal terms of one arm per step;
* **batched floor** per run-step = one ``mj_step`` of R arms in one model, per arm + the nominal terms of
  one arm per step.

The nominal terms are the ones the laws need (H0, C0 v + g0, g0 at the evaluation point) by Pinocchio's
cheapest algorithms for them, timed "without a Python call per term": the cheapest of ``crba`` +
``nonLinearEffects`` + ``computeGeneralizedGravity`` and of ``crba`` (world convention) + ``rnea`` (the
loop's two calls), each by per-arm calls and by one call of each over a model of 8 copies of the arm (the
binding's cost shared by 8 arms), per arm, and of one ``computeAllTerms`` per arm (see :func:`terms_timer`).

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
    return model_rollout_timer(mujoco.MjModel.from_xml_string(xml), q0, qd0, ctrl)


def model_rollout_timer(m: "mujoco.MjModel", q0: np.ndarray, qd0: np.ndarray, ctrl: np.ndarray):
    """:func:`rollout_timer` of a compiled model (a batch's R-arm model: q0, qd0 its whole qpos, qvel)."""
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
    """A callable timing once Pinocchio's cost of one arm's nominal terms (H0, C0 v + g0, g0) per step, us.

    Two ways to get the three terms, each timed with per-arm calls and with one call of each algorithm over a
    model of 8 copies of the arm (per arm):

    * ``three``: ``crba`` + ``nonLinearEffects`` + ``computeGeneralizedGravity``, one algorithm per term;
    * ``two``: ``crba`` in the world convention + ``rnea`` with zero acceleration (what the loop calls; g0 is
      then -A_lin^T g from crba's momentum matrix, a few multiplications in the loop's kernel, not counted here).

    Returns:
        A callable; each call returns ``floor`` (the cheapest of the five), ``three_per_arm``,
        ``three_forest_8``, ``two_per_arm``, ``two_forest_8`` and ``all_terms_call`` (one ``computeAllTerms``
        per arm: the same terms in one call, what a single small arm's loop calls).
    """
    rng = np.random.default_rng(seed)
    q, v = rng.uniform(-1, 1, model.nq), rng.uniform(-1, 1, model.nv)
    forest = _forest(model, FOREST_ARMS)
    fq, fv = np.tile(q, FOREST_ARMS), np.tile(v, FOREST_ARMS)
    n_f = max(1, n_calls // FOREST_ARMS)

    def three_of(m, qq, vv, reps):
        data = m.createData()

        def run():
            for _ in range(reps):
                pin.crba(m, data, qq)
                pin.nonLinearEffects(m, data, qq, vv)
                pin.computeGeneralizedGravity(m, data, qq)
        return run

    def two_of(m, qq, vv, reps):
        data, zero, world = m.createData(), np.zeros(m.nv), pin.Convention.WORLD

        def run():
            for _ in range(reps):
                pin.crba(m, data, qq, world)
                pin.rnea(m, data, qq, vv, zero)
        return run

    data = model.createData()

    def one():
        for _ in range(n_calls):
            pin.computeAllTerms(model, data, q, v)
    timed = {"three_per_arm": (three_of(model, q, v, n_calls), n_calls),
             "three_forest_8": (three_of(forest, fq, fv, n_f), n_f * FOREST_ARMS),
             "two_per_arm": (two_of(model, q, v, n_calls), n_calls),
             "two_forest_8": (two_of(forest, fq, fv, n_f), n_f * FOREST_ARMS),
             "all_terms_call": (one, n_calls)}
    for fn, _ in timed.values():  # warm-up
        fn()

    def once() -> dict[str, float]:
        out = {key: _best(fn, units, 1) for key, (fn, units) in timed.items()}
        out["floor"] = min(out.values())
        return out
    return once


def terms_breakdown(t: dict[str, float]) -> str:
    """The figures of :func:`terms_us` in words."""
    return (f"crba + nle + gravity: per-arm calls {t['three_per_arm']:.2f}, over a model of 8 arms "
            f"{t['three_forest_8']:.2f} per arm; crba (world) + rnea: per-arm {t['two_per_arm']:.2f}, over 8 arms "
            f"{t['two_forest_8']:.2f}; one computeAllTerms per arm {t['all_terms_call']:.2f}")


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
    print(f"{s.name}: C rollout {r:.2f} us/step; nominal terms {t['floor']:.2f} us/arm-step ({terms_breakdown(t)}); "
          f"single-run floor {r + t['floor']:.2f} us/step")


if __name__ == "__main__":
    main()
