"""Lockstep batches against the batched floor, at batch sizes 8, 32 and 64, measured in one process.

For each arm (the two-link thesis scenario, the Panda) and each batch size R, R runs of the scenario
(payloads spread over the nominal range) are built into one lockstep batch (vsc_robot.build.build_batch)
and run by vsc_robot.simulate.simulate_batch in this process (no pool: the closed loop only). Prints:

* the cost per run-step: batch wall time / (R x control steps), reset and trajectory views included;
* the batched floor per run-step (scripts/bench_floor.py): MuJoCo's C rollout of the same R-arm model through
  the batch's own torques, per arm and control period (as the single-run floor replays the run's), + Pinocchio's
  nominal terms of one arm by the cheapest way measured; their ratio (target <= 1.5x); beside it the ratio to
  the floor of a bare ``mj_step`` from rest without torque (what this script measured before);
* the spread of the cost per run-step from R = 8 to 64 (target: within 20 %), and the spreads of the floor
  and of the ratio beside it (a floor that falls with R takes the loop's cost with it);
* where the cost per run-step goes: the loop's own Pinocchio calls timed alone, the bare mj_step, and the
  rest (the compiled kernel, Python per step, the trajectories' views);
* the memory the batch's log takes (preallocated, R x rows x steps x n float64: the loop writes each
  step's row in place instead of appending; this is the memory-for-speed trade).

Loop and floors are interleaved, and every repetition measures every size (rotated order); best of --repeats. Compare the ratios, not the microseconds (shared machine).

    python scripts/bench_batch.py [--duration S] [--repeats R] [--sizes 8 32 64] [--scenarios oh1994_two_link panda]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import bench_floor  # scripts/bench_floor.py (this script's folder is on sys.path)
from vsc_robot import scenario
from vsc_robot.build import build, build_batch
from vsc_robot.controller import ARMS_PER_MODEL
from vsc_robot.run import simulate_batch_setups
from vsc_robot.simulate import LOG


def setups_for(name: str, n_runs: int, duration: float) -> list:
    """R built runs of scenario ``name``, true payloads spread over its nominal range."""
    s = scenario.load(name, {"sim.duration": duration})
    lo, hi = s.nominal.payload_min, s.nominal.payload_max
    loads = np.linspace(lo, hi, n_runs) if n_runs > 1 else [s.plant.payload]
    return [build(scenario.load(name, {"sim.duration": duration, "plant.payload": round(float(p), 9)}))
            for p in loads]


def bench(name: str, sizes: list[int], duration: float, repeats: int) -> tuple[list[float], list[float]]:
    """Prints one line per batch size; returns the costs per run-step and the floors, us.

    Every repetition measures every size (the sizes in a rotated order), so that a change of the machine's
    speed during the invocation reaches all sizes alike: the spread compares sizes, not moments.
    """
    one = setups_for(name, 1, duration)[0]
    n_steps = len(one.controller.ref)
    terms_once = bench_floor.terms_timer(one.controller.nominal.model)
    cases = []
    for R in sizes:
        batch = build_batch(setups_for(name, R, duration))
        out = simulate_batch_setups(batch)  # compile (or load from numba's cache), first touch of the log
        if any(not hasattr(o, "t") for o in out):
            raise SystemExit(f"{name} R={R}: a run diverged ({next(o for o in out if not hasattr(o, 't'))})")
        # The floor steps the batch's own R-arm model through the batch's own torques, in C (as the single-run
        # floor does): MuJoCo costs a little more per step when the arms move than at rest with no torque.
        n_sub = round(one.scenario.control_dt / batch.plant.dt)
        ctrl = np.repeat(np.stack([o.tau_cmd for o in out], axis=1).reshape(n_steps, -1), n_sub, axis=0)
        q0, qd0 = np.stack([st.q0 for st in batch.setups]).reshape(-1), np.stack([st.qd0 for st in batch.setups]).reshape(-1)
        roll = bench_floor.model_rollout_timer(batch.plant.model, q0, qd0, ctrl)
        del out
        cases.append({"R": R, "batch": batch, "step_once": lambda roll=roll, R=R: roll() / R, "n_sub": n_sub,
                      "rest_once": _step_timer(batch.plant.model, R),
                      "loop": [], "step": [], "rest": [], "terms": [], "own_terms": []})
    for rep in range(repeats):
        for c in cases[rep % len(cases):] + cases[:rep % len(cases)]:
            R, batch = c["R"], c["batch"]
            t0 = time.perf_counter()
            simulate_batch_setups(batch)
            c["loop"].append((time.perf_counter() - t0) / (R * n_steps) * 1e6)
            c["step"].append(c["step_once"]())
            c["rest"].append(c["rest_once"]())
            c["terms"].append(terms_once()["floor"])
            c["own_terms"].append(_own_terms_us(batch, n_steps))
    costs, floors = [], []
    for c in cases:
        R, batch = c["R"], c["batch"]
        rows = len(LOG) + len(batch.controller.signal_names)
        log_mb = R * rows * n_steps * batch.plant.n_joints * 8 / 1e6
        n_sub = c["n_sub"]  # physics steps per control period
        loop_us, floor = min(c["loop"]), n_sub * min(c["step"]) + min(c["terms"])
        per_repeat = sorted(lp / (n_sub * st + tm) for lp, st, tm in zip(c["loop"], c["step"], c["terms"]))
        costs.append(loop_us)
        floors.append(floor)
        print(f"{name:16s} R={R:3d}: {loop_us:6.2f} us per run-step; floor {floor:5.2f} (MuJoCo's C rollout of the "
              f"batch's torques {n_sub * min(c['step']):.2f} + nominal terms {min(c['terms']):.2f} per arm) -> {loop_us / floor:4.2f} x "
              f"(target <= 1.5: {'met' if loop_us / floor <= 1.5 else 'NOT met'}; within each repetition median "
              f"{per_repeat[len(per_repeat) // 2]:.2f} x); log {log_mb:.0f} MB")
        rest_floor = n_sub * min(c["rest"]) + min(c["terms"])
        print(f"{'':16s}        (against the floor of bare mj_step from rest without torque, {rest_floor:.2f}: "
              f"{loop_us / rest_floor:.2f} x)")
        rest = loop_us - min(c["own_terms"]) - n_sub * min(c["step"])
        print(f"{'':16s}        where it goes, us per run-step: the loop's Pinocchio calls (crba + rnea per group "
              f"of up to {ARMS_PER_MODEL} arms) {min(c['own_terms']):.2f}, MuJoCo's {n_sub} step(s) "
              f"{n_sub * min(c['step']):.2f}, the rest (kernel: sensor, estimator, law, log, actuator; Python per "
              f"step; trajectories) {rest:.2f}")
    return costs, floors


def _own_terms_us(batch, n_steps: int) -> float:
    """us per run-step of the loop's own nominal-terms calls alone (batch.controller.nominal_terms), n_steps of them."""
    calls = batch.controller.nominal_terms.calls
    t0 = time.perf_counter()
    for _ in range(n_steps):
        for call in calls:
            call()
    return (time.perf_counter() - t0) / (len(batch.setups) * n_steps) * 1e6


def _step_timer(model, n_runs: int, n_steps: int = 2000):
    """A callable timing n_steps bare mj_step of the R-arm ``model`` (an MjModel), us per arm-step."""
    import mujoco

    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)

    def once() -> float:
        t0 = time.perf_counter()
        for _ in range(n_steps):
            mujoco.mj_step(model, d)
        return (time.perf_counter() - t0) / (n_steps * n_runs) * 1e6
    once()
    return once


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=0.2, help="simulated time per run, s (default 0.2)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sizes", type=int, nargs="+", default=[8, 32, 64])
    ap.add_argument("--scenarios", nargs="+", default=["oh1994_two_link", "panda"])
    args = ap.parse_args()
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    for name in args.scenarios:
        costs, floors = bench(name, args.sizes, args.duration, args.repeats)
        if len(costs) > 1:
            spread = max(costs) / min(costs) - 1
            ratios = [c / f for c, f in zip(costs, floors)]
            trend = "falls" if costs[-1] < costs[0] else "grows"
            print(f"{name}: cost per run-step from R={args.sizes[0]} to {args.sizes[-1]}: spread {spread:.0%}, it "
                  f"{trend} with R (target within 20 %: {'met' if spread <= 0.2 else 'NOT met'}); the floor's spread "
                  f"{max(floors) / min(floors) - 1:.0%} (MuJoCo's fixed cost per step shared by more arms), the "
                  f"ratio's {max(ratios) / min(ratios) - 1:.0%}")
    print(f"(took {time.perf_counter() - t0:.0f} s; load average {os.getloadavg()[0]:.1f}, at the start {load0:.1f}: "
          "other processes share these cores, compare ratios from one invocation)")


if __name__ == "__main__":
    main()
