"""Closed-loop cost per step against a bare mj_step on the same model, measured in one process.

Usage: python scripts/bench.py [--scenario NAME] [--duration S] [--repeats R] [--pairs] [--python]

Prints us/step of the closed loop (sensor + controller + actuator + plant + logging) and of a bare
mj_step on the same model, and their ratio, for:
  * the thesis scenario (high_gain + oh1994; target <= 3.5x), and against the single-run floor
    (scripts/bench_floor.py: MuJoCo's C rollout of the same steps + Pinocchio's nominal terms of one arm
    per step, measured here; target <= 1.75x),
  * with --pairs, every built-in estimator x law pair (target <= 4x),
  * with --python, a user's controller written in Python (PD + gravity through the protocol), and
    the loop's own overhead on that path (a controller returning a constant torque).
Loop and baseline runs are interleaved and the best of R is kept, so both see the same machine load;
compare the ratios, not the microseconds (the machine is shared and noisy).
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

import bench_floor  # scripts/bench_floor.py (this script's folder is on sys.path)
from vsc_robot import scenario
from vsc_robot.build import build, build_rig, plant_xml
from vsc_robot.estimators import KINDS as ESTIMATORS
from vsc_robot.laws import KINDS as LAWS
from vsc_robot.plant import bare_step_cost_us
from vsc_robot.run import simulate_setup
from vsc_robot.simulate import simulate


def _best_ratio(run_once, xml: str, n_steps: int, repeats: int) -> tuple[float, float]:
    """(best loop us/step, best bare us/step), interleaved."""
    loop, bare = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run_once()
        loop.append((time.perf_counter() - t0) / n_steps * 1e6)
        bare.append(bare_step_cost_us(xml, n_steps=n_steps))
    return min(loop), min(bare)


def _line(label: str, loop: float, bare: float, target: float | None) -> str:
    tgt = f"   (target <= {target:g})" if target else ""
    return f"{label:40s} {loop:7.2f} us/step   bare {bare:5.2f} us   ratio {loop / bare:5.2f} x{tgt}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="oh1994_two_link")
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--pairs", action="store_true", help="every estimator x law pair")
    ap.add_argument("--python", action="store_true", help="a user's Python controller and the loop's overhead")
    args = ap.parse_args()
    base = {"sim.duration": args.duration}
    s = scenario.load(args.scenario, base)
    xml = plant_xml(s)
    simulate_setup(build(scenario.load(args.scenario, {"sim.duration": 0.01})))  # JIT warm-up, not timed
    setup = build(s)
    n_steps = len(setup.controller.ref)
    print(f"scenario {s.name}: {n_steps} control steps, control_dt = {s.control_dt:g} s, best of {args.repeats}")
    traj = simulate_setup(setup)
    n_sub = int(round(s.control_dt / s.plant.physics_dt))
    roll_once = bench_floor.rollout_timer(xml, setup.q0, setup.qd0, np.repeat(traj.tau_cmd, n_sub, axis=0))
    terms_once = bench_floor.terms_timer(setup.controller.nominal.model)
    loop, bare, roll, terms = [], [], [], []
    for _ in range(args.repeats):  # interleaved: the loop and its floors see the same machine load
        t0 = time.perf_counter()
        simulate_setup(setup)
        loop.append((time.perf_counter() - t0) / n_steps * 1e6)
        bare.append(bare_step_cost_us(xml, n_steps=n_steps))
        roll.append(roll_once() * n_sub)
        terms.append(terms_once())
    per_repeat = sorted(lp / (r + t["floor"]) for lp, r, t in zip(loop, roll, terms))
    loop, bare, roll = min(loop), min(bare), min(roll)
    terms = {key: min(t[key] for t in terms) for key in terms[0]}
    print(_line(f"{s.estimator.kind} + {s.controller.law}", loop, bare, 3.5))
    floor = roll + terms["floor"]
    print(f"single-run floor {floor:.2f} us/step = MuJoCo's C rollout of the run's steps {roll:.2f} + Pinocchio's "
          f"nominal terms {terms['floor']:.2f}, the cheapest of: {bench_floor.terms_breakdown(terms)}")
    print(f"single run / single-run floor = {loop / floor:.2f} x   (target <= 1.75: "
          f"{'met' if loop / floor <= 1.75 else 'NOT met'}); the loop calls " + (
              f"crba (world) + rnea per step ({terms['two_per_arm']:.2f} us)" if len(setup.controller.terms.calls) == 2
              else f"computeAllTerms per step ({terms['all_terms_call']:.2f} us: one call, cheaper for a small arm)"))
    print(f"    the same ratio within each repetition: median {per_repeat[len(per_repeat) // 2]:.2f} x, "
          f"range {per_repeat[0]:.2f}-{per_repeat[-1]:.2f} x (load changes between repetitions move the best-of ratio)")
    worst = 0.0
    if args.pairs:
        for est, law in itertools.product(ESTIMATORS, LAWS):
            st = build(scenario.load(args.scenario, {**base, "estimator.kind": est, "controller.law": law}))
            simulate_setup(st)  # warm-up of this pair's first call
            loop, bare = _best_ratio(lambda: simulate_setup(st), xml, n_steps, max(2, args.repeats // 2))
            worst = max(worst, loop / bare)
            print(_line(f"{est} + {law}", loop, bare, 4.0))
        print(f"worst pair: {worst:.2f} x (target <= 4)")
    if args.python:
        rig = build_rig(s)
        nominal, path, h = rig.nominal, rig.path, s.control_dt
        kp, kd = np.array([400.0, 200.0])[:rig.plant.n_joints], np.array([40.0, 20.0])[:rig.plant.n_joints]

        class PositionPD:
            def reset(self, t0, q_meas0):
                self.q_prev, self.v = q_meas0.copy(), np.zeros_like(q_meas0)

            def __call__(self, t, q_meas):
                self.v += 0.2 * ((q_meas - self.q_prev) / h - self.v)
                self.q_prev = q_meas
                th, thd, _ = path(t)
                return nominal.gravity(q_meas) + kp * (th - q_meas) + kd * (thd - self.v)

        constant = np.zeros(rig.plant.n_joints)

        def run(ctrl):
            return simulate(rig.plant, ctrl, q0=rig.q0, qd0=rig.qd0, duration=s.sim.duration, control_dt=h,
                            sensor=rig.sensor, ref=rig.ref)

        pd = PositionPD()
        zero_run = run(lambda t, q: constant)
        roll0 = bench_floor.rollout_timer(xml, rig.q0, rig.qd0, np.repeat(zero_run.tau_cmd, n_sub, axis=0))
        loop_pd, loop_0, mj = [], [], []
        for _ in range(args.repeats):  # interleaved, as above
            t0 = time.perf_counter()
            run(pd)
            loop_pd.append((time.perf_counter() - t0) / n_steps * 1e6)
            t0 = time.perf_counter()
            run(lambda t, q: constant)
            loop_0.append((time.perf_counter() - t0) / n_steps * 1e6)
            mj.append(roll0() * n_sub)
        loop_pd, loop_0, mj = min(loop_pd), min(loop_0), min(mj)
        print(_line("user Python controller (PD + gravity)", loop_pd, bare, None))
        print(_line("loop overhead (constant-torque function)", loop_0, bare, None))
        overhead = loop_0 - mj
        print(f"of the Python controller's {loop_pd:.1f} us/step, {overhead:.2f} us are the loop's own overhead "
              f"(sensor, checks, logging, actuator, the call itself; target <= 2: {'met' if overhead <= 2 else 'NOT met'}), "
              f"{mj:.1f} us MuJoCo (its C rollout of the same steps) and {loop_pd - loop_0:.1f} us the controller")
        print("memory for speed: the log is preallocated for the whole run (rows x steps x n float64, "
              f"{5 * n_steps * rig.plant.n_joints * 8 / 1e6:.1f} MB here) and written in place each step; "
              "the trajectory keeps its rows as views (no copy)")


if __name__ == "__main__":
    main()
