"""The cold first run: how long compiling the loop's kernels takes, apart from the loop.

Usage: python scripts/bench_compile.py [--scenario oh1994_two_link] [--repeat 1]

Each repetition runs the scenario (0.5 s of simulated time) in a new process with an empty numba cache
(a temporary ``NUMBA_CACHE_DIR``), then once more with the cache that run filled, and prints the compile
time per kernel, the warm load time and the loop time. The target (issue 17) is a cold compile of at most
15 s on a quiet 2-core machine; on a loaded machine the wall time reads several times longer, the CPU
time (also printed) much less so. This is a benchmark
printing what it measured, not a timed test.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter()
from vsc_robot import jit, scenario
from vsc_robot.build import build
from vsc_robot.run import simulate_setup
t_import = time.perf_counter() - t0
s = scenario.load(sys.argv[1], {"sim.duration": 0.5})
setup = build(s)
t1 = time.perf_counter()
u1 = resource.getrusage(resource.RUSAGE_SELF).ru_utime
traj = simulate_setup(setup)
total = time.perf_counter() - t1
cpu = resource.getrusage(resource.RUSAGE_SELF).ru_utime - u1
print(json.dumps({"import_s": t_import, "compile_s": jit.CLOCK.seconds, "loop_s": total - jit.CLOCK.seconds,
                  "by_kernel": jit.CLOCK.by_kernel, "steps": len(traj.t), "cpu_s": cpu}))
"""

TARGET_S = 15.0


def _child(scenario: str, cache: str) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    out = subprocess.run([sys.executable, "-c", CHILD, scenario], env=env, capture_output=True, text=True,
                         check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="oh1994_two_link")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    print(f"cold compile of the loop's kernels, {args.scenario}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f}")
    for i in range(args.repeat):
        with tempfile.TemporaryDirectory() as cache:
            cold = _child(args.scenario, cache)
            warm = _child(args.scenario, cache)
        kern = ", ".join(f"{k} {v:.1f} s" for k, v in sorted(cold["by_kernel"].items(), key=lambda kv: -kv[1]))
        print(f"[{i + 1}] cold: compile {cold['compile_s']:.1f} s wall, {cold['cpu_s']:.1f} s CPU ({kern}); "
              f"import {cold['import_s']:.1f} s; "
              f"loop {cold['loop_s'] * 1e3:.0f} ms for {cold['steps']:,} steps")
        print(f"    warm: load {warm['compile_s']:.2f} s; loop {warm['loop_s'] * 1e3:.0f} ms; "
              f"cold / target {cold['compile_s'] / TARGET_S:.2f} wall, {cold['cpu_s'] / TARGET_S:.2f} CPU "
              f"(target <= 1 on a quiet machine, where wall ~ CPU)")


if __name__ == "__main__":
    main()
