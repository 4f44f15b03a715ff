"""Per-call cost of the compiled estimator and law kernels from Python, against an empty kernel.

Usage: python scripts/bench_parts.py [--calls N] [--joints n] [--repeats R]
Prints us/call of each kernel called N times in a plain Python loop (what the loop pays per step
and part) and its ratio to an empty njit kernel with the same arguments, measured in the same
process (the dispatch floor).
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np

from vsc_robot.estimators import eso, kalman, levant
from vsc_robot.laws import super_twisting


@numba.njit(cache=True, nogil=True)
def _empty_update(k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
    pass


@numba.njit(cache=True, nogil=True)
def _empty_command(k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model):
    pass


def _time(call, n_calls: int, repeats: int) -> float:
    call(1)  # compile / warm
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for k in range(n_calls):
            call(k)
        best = min(best, (time.perf_counter() - t0) / n_calls * 1e6)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=100_000)
    ap.add_argument("--joints", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    n, h = args.joints, 1e-3
    v = [np.zeros(n) for _ in range(8)]
    q, th, thd, thdd, d, e1h, e2h, tau = v
    h0 = np.eye(n)
    rows = []
    st0, mat0 = np.zeros((4, n)), np.zeros((1, 1))
    base_u = _time(lambda k: _empty_update(k, st0, mat0, q, q, th, thd, d, e1h, e2h), args.calls, args.repeats)
    for name, mod, params in (("levant.update", levant, levant.LevantParams(L=10.0)),
                              ("eso.update", eso, eso.EsoParams(200.0)),
                              ("kalman.update", kalman, kalman.KalmanParams(10.0, 1e-8))):
        st, mat = mod.prepare(params, n, h)
        rows.append((name, _time(lambda k: mod.update(k, st, mat, q, q, th, thd, d, e1h, e2h), args.calls, args.repeats),
                     base_u))
    base_c = _time(lambda k: _empty_command(k, st0, mat0, th, thd, thdd, e1h, e2h, h0, q, q, tau, d),
                   args.calls, args.repeats)
    law = super_twisting.SuperTwistingParams(surface_slope=2.0, k1=8.0, k2=30.0, projection_cz=0.5, projection_cs=1.2)
    st, mat = super_twisting.prepare(law, None, None, n, h, np.full(n, np.inf))
    rows.append(("super_twisting.evaluation_point",
                 _time(lambda k: super_twisting.evaluation_point(st, mat, th, thd, e1h, e2h, q, d), args.calls,
                       args.repeats), base_u))
    rows.append(("super_twisting.command",
                 _time(lambda k: super_twisting.command(k, st, mat, th, thd, thdd, e1h, e2h, h0, q, q, tau, d),
                       args.calls, args.repeats), base_c))
    print(f"{args.calls} calls from Python, n = {n} joints, best of {args.repeats}")
    print(f"empty kernel, update signature : {base_u:6.3f} us/call")
    print(f"empty kernel, command signature: {base_c:6.3f} us/call")
    for name, us, base in rows:
        print(f"{name:32s}: {us:6.3f} us/call  ({us / base:4.2f} x the empty kernel)")


if __name__ == "__main__":
    main()
