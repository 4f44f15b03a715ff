"""Benchmark: a lockstep run against a controller node vs the same controller in process.

Measured in one process, one after the other, on the same scenario (oh1994_two_link, the built-in
high_gain + oh1994 composition, 10 kHz control):

* in process, compiled: the loop's fused kernels (``vsc-robot run``) -- the baseline;
* in process, protocol: the same composition called as a Python controller (the loop's protocol
  path, which a node run also takes): what the transport costs beyond the Python loop;
* against a node (``vsc-robot node ... --bind ADDRESS`` in its own process), per transport:
  ZeroMQ tcp:// and ipc://, plain rawtcp:// and unix://.

Printed per row: the round trip per step (p50, p99; SENSOR sent to COMMAND received), the run's wall
time per step, and that cost as a ratio to both in-process baselines. Each node run is also checked
bit for bit against the in-process run. Usage::

    python scripts/bench_node.py [--duration 1.0] [--transports tcp,ipc,rawtcp,unix]
"""

from __future__ import annotations

import argparse
import os
import selectors
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from vsc_robot import build as build_mod  # noqa: E402
from vsc_robot import scenario  # noqa: E402
from vsc_robot.node.client import NodeController  # noqa: E402
from vsc_robot.run import simulate_setup  # noqa: E402
from vsc_robot.simulate import simulate  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_node(address: str, duration: float) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "vsc_robot.cli", "node", "oh1994_two_link", "--bind", address,
                             "--duration", repr(duration), "--sessions", "1", "--idle-exit", "120"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=ROOT)
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    end = time.monotonic() + 300
    while time.monotonic() < end:
        if sel.select(1.0):
            line = proc.stdout.readline()
            if "serving" in line:
                return proc
            if not line:
                break
    proc.kill()
    raise SystemExit(f"bench_node: the node at {address} did not start")


def run_rig(s, controller):
    rig = build_mod.build_rig(s)
    t0 = time.perf_counter()
    traj = simulate(rig.plant, controller, q0=rig.q0, qd0=rig.qd0, duration=s.sim.duration, control_dt=s.control_dt,
                    sensor=rig.sensor, ref=rig.ref, slew_limit=s.actuator.slew_limit or None,
                    max_abs_velocity=s.sim.max_abs_velocity)
    return traj, time.perf_counter() - t0


class Wrapped:
    """The built-in composition as a protocol controller (the loop's Python path)."""

    def __init__(self, c):
        self.c, self.signal_names = c, c.signal_names
        self.signals = np.zeros((len(c.signal_names), c.n_joints))

    def __call__(self, t, q):
        tau = self.c(t, q)
        self.signals[:] = self.c.signals
        return tau


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1.0, help="simulated time, s (10 kHz: 10,000 steps per s)")
    ap.add_argument("--transports", default="tcp,ipc,rawtcp,unix")
    args = ap.parse_args()
    s = scenario.load("oh1994_two_link", {"sim.duration": args.duration})
    setup = build_mod.build(s)
    simulate_setup(setup)  # warm-up (kernels loaded)
    t0 = time.perf_counter()
    ref = simulate_setup(setup)
    base = (time.perf_counter() - t0) / len(ref.t)
    wrapped = Wrapped(build_mod.build(s).controller)
    run_rig(s, wrapped)
    wrapped.c.reset()
    proto_traj, wall = run_rig(s, Wrapped(build_mod.build(s).controller))
    proto = wall / len(ref.t)
    n = len(ref.t)
    print(f"bench_node: oh1994_two_link, {n:,} control steps (h = {s.control_dt:g} s), lockstep; ratios against the "
          "in-process runs measured here")
    rows = [("in process, compiled", None, None, base, True),
            ("in process, protocol path", None, None, proto,
             all(np.array_equal(getattr(ref, f), getattr(proto_traj, f)) for f in ("q", "tau_cmd")))]
    tmp = tempfile.mkdtemp(prefix="bench_node_")
    for scheme in args.transports.split(","):
        address = {"tcp": f"tcp://127.0.0.1:{free_port()}", "ipc": f"ipc://{tmp}/node.ipc",
                   "rawtcp": f"rawtcp://127.0.0.1:{free_port()}", "unix": f"unix://{tmp}/node.sock"}[scheme]
        proc = start_node(address, args.duration)
        try:
            node = NodeController(address, s, 2)
            traj, wall = run_rig(s, node)
            node.close()
            f = node.figures()
        finally:
            proc.kill()
            proc.communicate(timeout=30)
        same = all(np.array_equal(getattr(ref, k), getattr(traj, k)) for k in ("q", "qd", "q_meas", "tau_cmd", "tau"))
        rows.append((f"node over {scheme}://", f["node_rtt_p50_s"], f["node_rtt_p99_s"], wall / n, same))
    print(f"{'run':28s} {'rtt p50':>9s} {'rtt p99':>9s} {'per step':>10s} {'x compiled':>11s} {'x protocol':>11s}  "
          "bit for bit")
    for name, p50, p99, per, same in rows:
        us = (lambda v: "-" if v is None else f"{v * 1e6:.0f} us")
        print(f"{name:28s} {us(p50):>9s} {us(p99):>9s} {per * 1e6:>7.1f} us {per / base:>10.1f}x {per / proto:>10.2f}x"
              f"  {'yes' if same else 'NO'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
