"""Cost of one TrackingEnv.step against the loop's protocol path and bare mj_step, in one process.

Usage: python scripts/bench_env.py [--scenario NAME] [--control-dt H] [--duration S] [--repeats R]

Per control period (n_substeps physics steps) prints the cost of: ``TrackingEnv.step`` with a
constant action (the agent costs nothing), the same episode through ``vsc_robot.simulate.simulate``
with a constant protocol controller (the loop's Python path), and n_substeps bare ``mj_step`` on the
same model (vsc_robot.plant.bare_step_cost_us); and the ratios env / bare and env / loop.
Timings on a shared machine are noisy: compare the ratios.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vsc_robot import build, scenario
from vsc_robot.env import TrackingEnv
from vsc_robot.plant import bare_step_cost_us
from vsc_robot.simulate import simulate, substeps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="oh1994_two_link")
    ap.add_argument("--control-dt", type=float, default=1e-3, help="control period, s")
    ap.add_argument("--duration", type=float, default=2.0, help="simulated seconds per timing")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    s = scenario.load(args.scenario, {"sim.duration": args.duration, "controller.control_dt": args.control_dt})
    env = TrackingEnv(s)
    setup = build.build(s)
    n_sub = substeps(s.control_dt, s.plant.physics_dt)
    tau = np.zeros(env.n_joints)

    def constant(t, q_meas):
        return tau

    env_us, loop_us, bare_us = [], [], []
    for _ in range(args.repeats):  # interleaved, so all three see the same machine load
        env.reset()
        t0 = time.perf_counter()
        for _ in range(env.n_steps):
            env.step(tau)
        env_us.append((time.perf_counter() - t0) / env.n_steps * 1e6)
        t0 = time.perf_counter()
        traj = simulate(setup.plant, constant, q0=setup.q0, qd0=setup.qd0, duration=s.sim.duration,
                        control_dt=s.control_dt, sensor=setup.sensor, slew_limit=s.actuator.slew_limit or None,
                        max_abs_velocity=1e9)
        loop_us.append((time.perf_counter() - t0) / len(traj.t) * 1e6)
        bare_us.append(bare_step_cost_us(build.plant_xml(s), n_steps=env.n_steps * n_sub) * n_sub)
    e, lo, b = min(env_us), min(loop_us), min(bare_us)
    print(f"scenario {s.name}: {env.n_steps} control periods of {s.control_dt:g} s, {n_sub} physics steps each")
    print(f"TrackingEnv.step     : {e:8.2f} us/period (best of {args.repeats})")
    print(f"simulate, protocol   : {lo:8.2f} us/period")
    print(f"bare mj_step x {n_sub:<5d}: {b:8.2f} us/period")
    print(f"env / bare = {e / b:.2f} x, env / loop = {e / lo:.2f} x")
    # Construction: the environment builds the rig only (no law design); `vsc-robot run` builds everything.
    real = scenario.load("ur5_realistic")
    TrackingEnv(real)  # warm: MJCF composition, Pinocchio model, kernels
    t0 = time.perf_counter()
    TrackingEnv(real)
    env_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    build.build(real)
    full_s = time.perf_counter() - t0
    print(f"TrackingEnv('ur5_realistic') constructs in {env_s:.2f} s warm (target <= 3 s); the full build "
          f"with the law's design {full_s:.2f} s ({full_s / env_s:.1f} x)")


if __name__ == "__main__":
    main()
