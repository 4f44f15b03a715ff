"""The real arms' design and certification cost: the robust design against the thesis' synthesis, certify's wall time.

Usage: python scripts/bench_certify.py [--arms ur5,panda] [--no-certify]

For each arm, in one process:

* the thesis' design synthesis on ``<arm>_realistic_thesis`` (``vsc_robot.design.design_for_scenario``:
  the design the realistic arm shipped with before the robust law, the baseline);
* the robust law's design on ``<arm>_realistic`` (``vsc_robot.design.robust_torque_design``), and its
  ratio to the baseline (issue 22's target: within 2x);
* ``vsc-robot certify <arm>_realistic`` end to end (design, the thesis' condition, the falsification
  search; the target: at most 2 minutes on 2 cores), wall and CPU time.

Each design is timed twice and the second (warm: imports, Pinocchio models, numba's cache) is printed.
Wall times on a shared machine are noisy: the load average is printed beside them.
"""

from __future__ import annotations

import argparse
import os
import time

from vsc_robot import paths, scenario
from vsc_robot.design import design_for_scenario, robust_torque_design
from vsc_robot.scenario_nominal import nominal_model

CERTIFY_TARGET_S = 120.0
DESIGN_RATIO_TARGET = 2.0


def _timed(fn) -> float:
    fn()  # warm-up: imports, model construction caches
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", default="ur5,panda", help="comma-separated arm names (ur5, panda)")
    ap.add_argument("--no-certify", action="store_true", help="time the designs only")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"{'arm':6s} {'thesis design s':>16s} {'robust design s':>16s} {'ratio':>6s} {'certify wall s':>15s} "
          f"{'CPU s':>7s} {'certified':>10s}")
    for arm in args.arms.split(","):
        s_thesis = scenario.load(f"{arm}_realistic_thesis")
        s_robust = scenario.load(f"{arm}_realistic")
        t_thesis = _timed(lambda: design_for_scenario(s_thesis, nominal_model(s_thesis), paths.from_spec(s_thesis.path)))
        t_robust = _timed(lambda: robust_torque_design(s_robust, nominal_model(s_robust), paths.from_spec(s_robust.path)))
        wall = cpu = float("nan")
        verdict = "-"
        if not args.no_certify:
            from vsc_robot.certify import certify

            w0, c0 = time.perf_counter(), time.process_time()
            cert = certify(s_robust)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            verdict = "yes" if cert["certified"] else "no"
        ratio = t_robust / t_thesis
        print(f"{arm:6s} {t_thesis:16.2f} {t_robust:16.2f} {ratio:6.2f} {wall:15.1f} {cpu:7.1f} {verdict:>10s}")
        print(f"       robust design within {DESIGN_RATIO_TARGET:g}x of the thesis' synthesis: "
              f"{'yes' if ratio <= DESIGN_RATIO_TARGET else 'NO'}"
              + ("" if args.no_certify else f"; certify within {CERTIFY_TARGET_S:g} s: "
                 f"{'yes' if wall <= CERTIFY_TARGET_S else 'NO'} (CPU in this process only: the thesis' condition "
                 "runs on a second process)"))
    print(f"load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
