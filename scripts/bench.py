"""Closed-loop cost per step of the thesis scenario against a bare mj_step, in one process.

Usage: python scripts/bench.py [--duration S] [--repeats R]
Prints us/step of the closed loop (controller + plant + logging), us per bare
mj_step on the same model, and their ratio (target <= 4).
"""

from __future__ import annotations

import argparse
import time

from vsc_robot import scenario
from vsc_robot.build import build, plant_xml
from vsc_robot.plant import bare_step_cost_us
from vsc_robot.run import simulate_setup


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="oh1994_two_link")
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    s = scenario.load(args.scenario, {"sim.duration": args.duration})
    setup = build(s)
    simulate_setup(build(scenario.load(args.scenario, {"sim.duration": 0.01})))  # JIT warm-up, not timed
    loop_us, bare_us = [], []
    for _ in range(args.repeats):  # interleaved, so both see the same machine load
        t0 = time.perf_counter()
        traj = simulate_setup(setup)
        loop_us.append((time.perf_counter() - t0) / len(traj.t) * 1e6)
        bare_us.append(bare_step_cost_us(plant_xml(s), n_steps=len(traj.t)))
    lo, bo = min(loop_us), min(bare_us)
    print(f"scenario {s.name}: {len(traj.t)} control steps, control_dt = {s.control_dt:g} s")
    print(f"closed loop : {lo:8.2f} us/step (best of {args.repeats}; all: {', '.join(f'{x:.1f}' for x in loop_us)})")
    print(f"bare mj_step: {bo:8.2f} us/step (best of {args.repeats}; all: {', '.join(f'{x:.1f}' for x in bare_us)})")
    print(f"ratio       : {lo / bo:8.2f} x   (target <= 4)")


if __name__ == "__main__":
    main()
