"""Per-run overhead outside the closed loop, as a fraction of the loop time, on a 5 s thesis run in a sweep.

A sweep's worker runs a lockstep batch (here 8 runs of the thesis scenario, payloads over the nominal
range), then writes each run's directory (vsc_robot.run.write_run): metrics, trajectory.npz, the manifest
(size and checksum of every file, checked when a run is read back: trajectory.npz's CRC-32 as its writer
computed it, the small files' SHA-256) and the atomic publication. Prints the
loop time per run (batch wall time / 8) and each part of the per-run overhead, best of --repeats, and
their sum as a fraction of the loop (target <= 10 %). Without a recording (a sweep's default). Then the CRC-32
of the run's own trajectory arrays (the bytes write_npz checks): zlib.crc32 against vsc_robot.checksum.crc32
(PCLMULQDQ folding where the CPU has it), best of --repeats each, interleaved in this process, as a ratio.

    python scripts/bench_overhead.py [--duration 5] [--repeats 5] [--batch 8]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

import zlib

from vsc_robot import checksum
from vsc_robot import metrics as metrics_mod
from vsc_robot import outputs, scenario
from vsc_robot.build import build, build_batch
from vsc_robot.run import simulate_batch_setups, write_run


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


_KERNEL_NAMES = {0: "zlib.crc32: no pclmul, or the JIT off", 1: "PCLMULQDQ folding, xmm",
                 2: "VPCLMULQDQ folding, ymm", 4: "VPCLMULQDQ folding, zmm"}


def _crc_times(arrays: list[np.ndarray], repeats: int) -> tuple[float, float, int]:
    """Best-of-``repeats`` seconds of zlib.crc32 and checksum.crc32 over ``arrays``' bytes (interleaved), and
    the bytes."""
    views = [memoryview(np.ascontiguousarray(a).reshape(-1)).cast("B") for a in arrays if np.ndim(a)]
    for v in views:  # the same value, and the kernel compiled or loaded before timing
        if checksum.crc32(v) != zlib.crc32(v):
            raise SystemExit("checksum.crc32 differs from zlib.crc32 on the trajectory's bytes")
    best = {zlib.crc32: np.inf, checksum.crc32: np.inf}
    for _ in range(max(repeats, 5)):
        for fn in best:
            best[fn] = min(best[fn], _timed(lambda: [fn(v) for v in views]))
    return best[zlib.crc32], best[checksum.crc32], sum(v.nbytes for v in views)


def _kernel_widths(arrays: list[np.ndarray], repeats: int) -> dict[str, float]:
    """zlib.crc32's time over each kernel width's this CPU has (xmm, ymm, zmm; the widest is what crc32 uses), on
    the arrays' bytes: ratios, best of ``repeats`` each, interleaved."""
    views = []
    for a in arrays:
        if np.ndim(a) and a.nbytes >= checksum.SMALL_BYTES:
            v = np.frombuffer(np.ascontiguousarray(a), dtype=np.uint8)
            v.flags.writeable = False
            views.append(v)
    fns = {"zlib": lambda v: zlib.crc32(v)}
    for lanes in (1, 2, 4):
        if 0 < lanes <= checksum.LANES:
            fns[{1: "xmm", 2: "ymm", 4: "zmm"}[lanes]] = lambda v, k=checksum._KERNELS[lanes]: k(v, 0)
    best = dict.fromkeys(fns, np.inf)
    for _ in range(max(repeats, 5) + 1):
        for name, fn in fns.items():
            best[name] = min(best[name], _timed(lambda: [fn(v) for v in views]))
    return {name: best["zlib"] / t for name, t in best.items() if name != "zlib"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--scenario", default="oh1994_two_link")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    over = {"sim.duration": args.duration, "sim.window": [min(1.0, args.duration / 2), args.duration]}
    s = scenario.load(args.scenario, over)
    loads = np.linspace(s.nominal.payload_min, s.nominal.payload_max, args.batch)
    setups = [build(scenario.load(args.scenario, {**over, "plant.payload": round(float(p), 9)})) for p in loads]
    batch = build_batch(setups)
    simulate_batch_setups(batch)  # compile or load the kernels
    best: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for i in range(args.repeats):
            t0 = time.perf_counter()
            outs = simulate_batch_setups(batch)
            loop = (time.perf_counter() - t0) / args.batch
            traj, st = outs[0], setups[0]
            parts = {
                "metrics": _timed(lambda: metrics_mod.compute(traj, st.scenario)),
                "trajectory write": _timed(lambda: traj.save(tmp / f"t{i}.npz")),
            }
            run_dir = tmp / f"m{i}"
            run_dir.mkdir()
            digest = traj.save(run_dir / "trajectory.npz")
            # as write_run does it: the trajectory's CRC-32 from its writer, the small files' SHA-256 read back
            parts["manifest"] = _timed(lambda: outputs.write_manifest(run_dir, digests={"trajectory.npz": digest}))
            parts["write_run (all of it)"] = _timed(lambda: write_run(st, traj, tmp / "runs", f"r{i}", False, 0.0))
            (run_dir / "manifest.json").unlink()
            sha = _timed(lambda: outputs.write_manifest(run_dir))  # reading the file back for its SHA-256
            best["(manifest re-reading the file: SHA-256)"] = min(best.get("(manifest re-reading the file: SHA-256)",
                                                                           np.inf), sha)
            for key, value in {"loop": loop, **parts}.items():
                best[key] = min(best.get(key, np.inf), value)
        size = (tmp / "t0.npz").stat().st_size
        with np.load(tmp / "t0.npz") as z:
            t_zlib, t_fast, n_crc = _crc_times([z[k] for k in z.files], args.repeats)
            widths = _kernel_widths([z[k] for k in z.files], args.repeats)
    loop = best.pop("loop")
    total = best["write_run (all of it)"]
    sha = best.pop("(manifest re-reading the file: SHA-256)")
    print(f"{args.scenario}, T = {args.duration:g} s ({len(batch.setups[0].controller.ref)} steps), lockstep batch of "
          f"{args.batch}: loop {loop * 1e3:.1f} ms per run (best of {args.repeats})")
    for key, value in best.items():
        print(f"  {key:24s} {value * 1e3:6.1f} ms  = {value / loop:6.1%} of the loop")
    print(f"per-run overhead / loop = {total / loop:.1%}   (target <= 10 %: {'met' if total / loop <= 0.10 else 'NOT met'}); "
          f"trajectory.npz {size / 1e6:.1f} MB (uncompressed: compression would save ~20 % of the bytes for ~20x "
          "the write time; the memory-for-speed trade)")
    print(f"(the manifest re-reading trajectory.npz for its SHA-256, as before the writer kept its CRC-32: "
          f"{sha * 1e3:.1f} ms = {sha / loop:.1%} of the loop)")
    print(f"CRC-32 of the trajectory's arrays ({n_crc / 1e6:.1f} MB): zlib.crc32 {t_zlib * 1e3:.2f} ms "
          f"({n_crc / t_zlib / 1e9:.1f} GB/s), checksum.crc32 {t_fast * 1e3:.2f} ms ({n_crc / t_fast / 1e9:.1f} GB/s): "
          f"{t_zlib / t_fast:.1f}x ({_KERNEL_NAMES[checksum.LANES]}; "
          f"zlib {zlib.ZLIB_RUNTIME_VERSION})")
    if widths:
        print("  each kernel width on the arrays of >= SMALL_BYTES (the whole 16-byte blocks), zlib.crc32's time / the "
              "kernel's: " + ", ".join(f"{name} {ratio:.1f}x" for name, ratio in widths.items()))
    print(f"(load average {os.getloadavg()[0]:.1f}, at the start {load0:.1f})")


if __name__ == "__main__":
    main()
