"""The controller as a node (vsc_robot.node): wire records, lockstep bit for bit, errors, liveness, real time.

References are independent of the node code: the in-process run of the same controller (bit for bit,
one environment), torques recomputed in this process from the logged measurements, and peers that
speak the protocol with nothing but ``socket`` and ``struct`` (a fake node, a fake simulator) or C.
Every process a test starts is bounded (--sessions / --idle-exit / timeouts) and killed at the end.
"""

from __future__ import annotations

import json
import os
import selectors
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from vsc_robot import scenario, testbed
from vsc_robot.cli import main
from vsc_robot.node import delay
from vsc_robot.node import protocol as P
from vsc_robot.node.client import write_node_run
from vsc_robot.run import simulate_scenario
from vsc_robot.trajectory import Trajectory

ROOT = Path(__file__).resolve().parents[1]
ARRAYS = ("q", "qd", "q_meas", "tau_cmd", "tau")
#: The short two-link run the lockstep tests use (3001 steps at 10 kHz).
SHORT = ["--duration", "0.3"]
ENV = {**os.environ, "MUJOCO_GL": "egl", "PYTHONUNBUFFERED": "1"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Node:
    """A ``vsc-robot node`` process; waits for its 'serving' line; killed on exit."""

    def __init__(self, args: list[str], env: dict | None = None, timeout_s: float = 240.0):
        self.proc = subprocess.Popen([sys.executable, "-m", "vsc_robot.cli", "node", *args], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, env={**ENV, **(env or {})}, cwd=ROOT)
        self.out: list[str] = []
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if sel.select(1.0):
                line = self.proc.stdout.readline()
                if not line:
                    break
                self.out.append(line)
                if "serving" in line:
                    return
        self.stop()
        raise AssertionError(f"node did not start: {self.out} {self.proc.stderr.read()}")

    def stop(self) -> tuple[str, str]:
        if self.proc.poll() is None:
            self.proc.kill()
        out, err = self.proc.communicate(timeout=30)
        return "".join(self.out) + out, err

    def __enter__(self):
        return self

    def __exit__(self, *_):
        self.stop()


def run_cli(args: list[str], capsys) -> tuple[int, str, str]:
    code = main(args)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def load_run(directory: Path) -> tuple[Trajectory, dict]:
    return Trajectory.load(directory / "trajectory.npz"), json.loads((directory / "metrics.json").read_text())


def assert_same_run(a: Trajectory, b: Trajectory, signals=None) -> None:
    for f in ARRAYS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    for k in (a.signals if signals is None else signals):
        assert np.array_equal(a.signals[k], b.signals[k]), k
    assert (a.qd_hat is None) == (b.qd_hat is None) and (a.qd_hat is None or np.array_equal(a.qd_hat, b.qd_hat))


# -------------------------------------------------------------------------------------------------- the records

def test_records_are_the_documented_bytes():
    """Offsets and sizes of docs/node_protocol.md, built field by field with struct (not with the packers)."""
    digest = bytes(range(32))
    hello = P.pack_hello(P.Hello(2, P.REALTIME, 1e-3, 501, digest))
    assert len(hello) == 64
    assert hello[:8] == b"VSCN" + struct.pack("<HH", 1, 1)
    assert struct.unpack_from("<IIdQ", hello, 8) == (2, 1, 1e-3, 501) and hello[32:64] == digest
    w = P.pack_welcome(P.Welcome(2, 1e-3, digest, "lab", "high_gain", "oh1994",
                                 (P.SignalSpec("e1_hat", "rad", "estimate"),)))
    assert len(w) == 168 + 128
    assert struct.unpack_from("<HHIId", w, 4) == (1, 2, 2, 1, 1e-3) and w[24:56] == digest
    assert w[56:59] == b"lab" and w[59:120] == bytes(61) and w[120:129] == b"high_gain" and w[144:150] == b"oh1994"
    assert w[168:174] == b"e1_hat" and w[200:203] == b"rad" and w[216:224] == b"estimate"
    buf = bytearray(P.sensor_size(3))
    P.pack_sensor_into(buf, 7, 0.0007, 123)
    assert len(buf) == 56 and struct.unpack_from("<4sHHQdQ", buf) == (b"VSCN", 1, 4, 7, 0.0007, 123)
    assert P.command_size(2, 0) == 40 and P.command_size(7, 2) == 24 + 8 * 7 * 3
    assert len(P.pack_refuse(4, "x" * 999)) == 264 and len(P.pack_error(3, "y")) == 264 and len(P.pack_bye(5)) == 24
    assert P.unpack_welcome(w).signals[0] == P.SignalSpec("e1_hat", "rad", "estimate")
    assert P.unpack_refuse(P.pack_refuse(4, "é" * 200))[1] == "é" * 124  # cut at a whole character
    with pytest.raises(P.ProtocolError):
        P.kind_of(b"VSCX" + bytes(60))


def test_scenario_hash_covers_the_controller_fields_only():
    s = scenario.load("oh1994_two_link")
    same = [scenario.load("oh1994_two_link", {k: v}) for k, v in
            (("seed", 5), ("plant.payload", 0.9), ("sim.window", [0.5, 2.0]), ("sim.max_abs_velocity", 50.0))]
    assert all(P.scenario_hash(x) == P.scenario_hash(s) for x in same)  # what the designer cannot know, or the guard
    other = [scenario.load("oh1994_two_link", {k: v}) for k, v in
             (("estimator.eps", 0.004), ("sim.duration", 2.0), ("nominal.payload", 0.5), ("sensor.noise_std", 1e-4))]
    assert len({P.scenario_hash(x) for x in other} | {P.scenario_hash(s)}) == 5


# ------------------------------------------------------------------------------------ lockstep: bit for bit

@pytest.fixture(scope="module")
def builtin_node():
    """The scenario's built-in composition served over ZeroMQ TCP (oh1994_two_link, 0.3 s)."""
    address = f"tcp://127.0.0.1:{free_port()}"
    with Node(["oh1994_two_link", "--bind", address, *SHORT, "--idle-exit", "300"]) as node:
        node.address = address
        yield node


def test_lockstep_builtin_equals_in_process(builtin_node, tmp_path, capsys):
    code, out, err = run_cli(["run", "oh1994_two_link", *SHORT, "--node", builtin_node.address, "--out",
                              str(tmp_path), "--no-recording"], capsys)
    assert code == 0, err
    assert "round trip p50" in out and "lockstep" in out
    code, _, err = run_cli(["run", "oh1994_two_link", *SHORT, "--out", str(tmp_path), "--no-recording"], capsys)
    assert code == 0, err
    (node_dir,) = tmp_path.glob("*node=lockstep*")
    (own_dir,) = [d for d in tmp_path.iterdir() if d.is_dir() and "node" not in d.name and d.name[0] != "."]
    a, ma = load_run(own_dir)
    b, mb = load_run(node_dir)
    assert_same_run(a, b)
    assert {k: v for k, v in mb.items() if not k.startswith("node_")} == ma
    assert mb["node_steps"] == len(a.t) == 3001 and 0 < mb["node_rtt_p50_s"] <= mb["node_rtt_p99_s"]
    assert np.all(b.signals["node_rtt"] > 0) and np.all(b.signals["node_delay"] == 0)
    prov = json.loads((node_dir / "controller.json").read_text())
    assert prov["node"] == builtin_node.address and prov["label"] == "high_gain + oh1994"


def test_handshake_mismatch_refused_on_both_sides_and_the_node_lives_on(builtin_node, tmp_path, capsys):
    code, _, err = run_cli(["run", "oh1994_two_link", "--duration", "0.4", "--node", builtin_node.address,
                            "--out", str(tmp_path)], capsys)
    assert code == 2 and err.count("\n") == 1
    assert "refused the run" in err and "scenario hash" in err
    assert not any(tmp_path.iterdir())
    # A simulator that goes away mid-run (no BYE): the node serves the next one.
    s = scenario.load("oh1994_two_link", {"sim.duration": 0.3})
    from vsc_robot.node.client import NodeController

    nc = NodeController(builtin_node.address, s, 2)
    for k in range(5):
        nc(k * s.control_dt, np.array([-1.37, 2.97]))
    nc.channel.close()
    res = write_node_run(s, builtin_node.address, tmp_path, record=False)
    assert res.status == "ok" and res.n_steps == 3001


USER_CONTROLLER = '''
import os, signal, time
import numpy as np
import vsc_robot


class PositionPD:
    """PD + nominal gravity on measured positions; filtered backward difference (the docs' example)."""

    signal_names = ("qd_hat",)
    signal_info = {"qd_hat": ("velocity estimate", "rad/s")}

    def __init__(self, s):
        self.path, self.nominal, self.h = vsc_robot.desired_path(s), vsc_robot.nominal_model(s), s.control_dt
        self.a = 1.0 - np.exp(-2.0 * np.pi * 30.0 * self.h)
        self.kill_at = int(os.environ.get("VSC_TEST_KILL_AT", "-1"))
        self.sleep_at = int(os.environ.get("VSC_TEST_SLEEP_AT", "-1"))
        self.k = 0
        self.signals = np.zeros((1, 2))

    def reset(self, t0, q_meas0):
        self.q_prev, self.signals, self.k = q_meas0.copy(), np.zeros((1, len(q_meas0))), 0

    def __call__(self, t, q_meas):
        if self.k == self.kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        if self.k == self.sleep_at:
            time.sleep(2.0)
        self.k += 1
        qd_hat = self.signals[0]
        qd_hat += self.a * ((q_meas - self.q_prev) / self.h - qd_hat)
        self.q_prev = q_meas.copy()
        th, th_dot, _ = self.path(t)
        return self.nominal.gravity(q_meas) + 400.0 * (th - q_meas) + 40.0 * (th_dot - qd_hat)


def make(s):
    return PositionPD(s)


class StatelessPD:
    """tau = g0(q_meas) + kp (theta_d(t) - q_meas): a pure function of (t, q_meas); sleeps on chosen steps."""

    def __init__(self, s):
        self.path, self.nominal, self.h = vsc_robot.desired_path(s), vsc_robot.nominal_model(s), s.control_dt
        spec = os.environ.get("VSC_TEST_SLOW", "")  # "FIRST-LAST:SECONDS"
        if spec:
            span, secs = spec.split(":")
            a, b = span.split("-")
            self.slow, self.secs = range(int(a), int(b) + 1), float(secs)
        else:
            self.slow, self.secs = range(0), 0.0

    def __call__(self, t, q_meas):
        if int(round(t / self.h)) in self.slow:
            time.sleep(self.secs)
        return self.nominal.gravity(q_meas) + 200.0 * (self.path(t)[0] - q_meas)


def stateless(s):
    return StatelessPD(s)
'''


@pytest.fixture
def user_file(tmp_path) -> Path:
    f = tmp_path / "my_controller.py"
    f.write_text(USER_CONTROLLER)
    return f


def test_lockstep_user_controller_over_plain_tcp_equals_in_process(user_file, tmp_path):
    address = f"rawtcp://127.0.0.1:{free_port()}"
    spec = f"{user_file}:make"
    s = scenario.load("oh1994_two_link", {"sim.duration": 0.3})
    with Node(["oh1994_two_link", "--bind", address, *SHORT, "--controller", spec, "--sessions", "1",
               "--idle-exit", "120"]) as node:
        res = write_node_run(s, address, tmp_path, record=False)
        out, _ = node.stop()
    ref = testbed.run_controller(s, testbed.load_controller(spec, s))
    b, m = load_run(res.directory)
    assert_same_run(ref, b, [])
    assert ref.qd_hat is not None  # the controller's qd_hat signal travelled (the run's velocity estimate)
    assert b.signal_info["qd_hat"] == ("velocity estimate", "rad/s")
    assert "session ended (complete) after 3001 steps" in out


# ----------------------------------------------------------------------------- a node that dies or stalls

@pytest.mark.slow
def test_killed_node_is_one_line_exit_2_nothing_written_and_a_restarted_node_works(user_file, tmp_path, capsys):
    address = f"tcp://127.0.0.1:{free_port()}"
    args = ["oh1994_two_link", "--bind", address, *SHORT, "--controller", f"{user_file}:make", "--idle-exit", "120"]
    run = ["run", "oh1994_two_link", *SHORT, "--node", address, "--out", str(tmp_path / "runs"), "--no-recording"]
    with Node(args, env={"VSC_TEST_KILL_AT": "200"}) as node:
        t0 = time.monotonic()
        code, _, err = run_cli(run, capsys)
        assert time.monotonic() - t0 < 4.0  # the disconnect is seen at once, not at the watchdog
        node.proc.wait(timeout=10)
    assert code == 2 and err.count("\n") == 1 and "went away at step 200" in err, err
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())
    with Node(args):
        code, out, err = run_cli(run, capsys)
    assert code == 0, err
    assert len(list((tmp_path / "runs").glob("*node=lockstep*/metrics.json"))) == 1


@pytest.mark.slow
def test_stalled_node_ends_the_run_at_the_watchdog_naming_the_step(user_file, tmp_path, capsys):
    address = f"unix://{tmp_path}/node.sock"
    args = ["oh1994_two_link", "--bind", address, *SHORT, "--controller", f"{user_file}:make", "--idle-exit", "60"]
    with Node(args, env={"VSC_TEST_SLEEP_AT": "50"}):
        code, _, err = run_cli(["run", "oh1994_two_link", *SHORT, "--node", address, "--watchdog", "0.5", "--out",
                                str(tmp_path / "runs")], capsys)
    assert code == 2 and err.count("\n") == 1
    assert "stalled: no command for step 50 (t = 0.0050 s) within the 0.5 s watchdog" in err
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


# ------------------------------------------------------- a node from socket + struct only (no package code)

def raw_node(port_box: list, behaviour: str, kp=150.0, kd=8.0, ready: threading.Event | None = None):
    """A one-session node on rawtcp, speaking the protocol with socket + struct; ``behaviour`` picks a fault."""
    ls = socket.socket()
    ls.bind(("127.0.0.1", 0))
    ls.listen(1)
    ls.settimeout(60)
    port_box.append(ls.getsockname()[1])
    if ready:
        ready.set()
    conn, _ = ls.accept()
    conn.settimeout(60)
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def read():
        head = b""
        while len(head) < 4:
            c = conn.recv(4 - len(head))
            if not c:
                return None
            head += c
        (size,) = struct.unpack("<I", head)
        body = b""
        while len(body) < size:
            c = conn.recv(size - len(body))
            if not c:
                return None
            body += c
        return body

    def write(rec):
        conn.sendall(struct.pack("<I", len(rec)) + rec)

    try:
        hello = read()
        magic, version, kind, n, mode, dt, n_steps, digest = struct.unpack("<4sHHIIdQ32s", hello)
        assert (magic, version, kind) == (b"VSCN", 1, 1)
        write(struct.pack("<4sHHIId32s64s24s24s", b"VSCN", 1, 2, n, 0, dt, digest, b"raw python node", b"", b""))
        q_ref = q_prev = None
        while (rec := read()) is not None:
            magic, version, kind = struct.unpack_from("<4sHH", rec)
            if kind == 7:
                break
            step, t, _ = struct.unpack_from("<QdQ", rec, 8)
            q = struct.unpack_from(f"<{n}d", rec, 32)
            if step == 0:
                q_ref = q_prev = q
            tau = [kp * (q_ref[i] - q[i]) - kd * ((q[i] - q_prev[i]) / dt) for i in range(n)]
            q_prev = q
            if behaviour == "garbage" and step == 30:
                write(b"\x00garbage\x00" * 3)
                continue
            if behaviour == "wrong_step" and step == 30:
                step += 1
            if behaviour == "joints" and step == 30:
                tau.append(0.0)
            if behaviour == "nan" and step == 30:
                tau[1] = float("nan")
            write(struct.pack("<4sHHQQ", b"VSCN", 1, 5, step, 1000) + struct.pack(f"<{len(tau)}d", *tau))
    finally:
        conn.close()
        ls.close()


def in_process_pd(kp=150.0, kd=8.0):
    class PD:
        def reset(self, t0, q0):
            self.q_ref = self.q_prev = q0.copy()

        def __call__(self, t, q):
            tau = np.array([kp * (self.q_ref[i] - q[i]) - kd * ((q[i] - self.q_prev[i]) / h) for i in range(len(q))])
            self.q_prev = q.copy()
            return tau

    h = S_RAW.control_dt
    return PD()


S_RAW = scenario.load("oh1994_two_link", {"sim.duration": 0.05})


def start_raw(behaviour: str) -> tuple[str, threading.Thread]:
    box, ready = [], threading.Event()
    th = threading.Thread(target=raw_node, args=(box, behaviour), kwargs={"ready": ready}, daemon=True)
    th.start()
    ready.wait(10)
    return f"rawtcp://127.0.0.1:{box[0]}", th


def test_a_raw_socket_node_runs_bit_for_bit_like_the_same_law_in_process(tmp_path):
    address, th = start_raw("good")
    res = write_node_run(S_RAW, address, tmp_path, record=False)
    th.join(10)
    b, m = load_run(res.directory)
    assert_same_run(testbed.run_controller(S_RAW, in_process_pd()), b, [])
    assert m["node_label"] == "raw python node" and np.allclose(b.signals["node_compute"], 1e-6, rtol=1e-12)


@pytest.mark.parametrize("behaviour, message", [
    ("garbage", "sent garbage at step 30 (t = 0.0030 s): 27 bytes without the VSCN header"),
    ("wrong_step", "answered step 31 to step 30"),
    ("joints", "sent 3 torques at step 30 (t = 0.0030 s); the arm has 2 joints"),
    ("nan", "sent a non-finite torque at step 30 (joint 2: nan)"),
])
def test_a_misbehaving_node_is_a_named_error_and_nothing_is_written(behaviour, message, tmp_path, capsys):
    address, th = start_raw(behaviour)
    code, _, err = run_cli(["run", "oh1994_two_link", "--duration", "0.05", "--node", address, "--out",
                            str(tmp_path / "runs")], capsys)
    th.join(10)
    assert code == 2 and err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


# --------------------------------------------------------- a simulator from socket + struct against the node

def test_a_raw_socket_simulator_gets_the_in_process_torques_and_the_node_survives_it(tmp_path):
    s = scenario.load("oh1994_two_link", {"sim.duration": 0.3})
    ref = simulate_scenario(s)
    port = free_port()
    digest = P.scenario_hash(s)  # the hash's definition (docs/node_protocol.md); everything else is struct

    def connect():
        c = socket.create_connection(("127.0.0.1", port), timeout=30)
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return c

    def send(c, rec):
        c.sendall(struct.pack("<I", len(rec)) + rec)

    def read(c):
        buf = b""
        while len(buf) < 4:
            buf += c.recv(4 - len(buf))
        (size,) = struct.unpack("<I", buf)
        body = b""
        while len(body) < size:
            body += c.recv(size - len(body))
        return body

    def hello(n=2):
        return struct.pack("<4sHHIIdQ32s", b"VSCN", 1, 1, n, 0, s.control_dt, 3001, digest)

    with Node(["oh1994_two_link", "--bind", f"rawtcp://127.0.0.1:{port}", *SHORT, "--idle-exit", "60"]) as node:
        c = connect()
        send(c, hello(n=3))
        rec = read(c)
        assert struct.unpack_from("<4sHHI", rec) == (b"VSCN", 1, 3, P.REFUSE_JOINTS) and b"joint count 3" in rec
        send(c, hello())
        rec = read(c)
        assert struct.unpack_from("<4sHHII", rec)[2:] == (2, 2, 6)  # WELCOME, 2 joints, 6 signals
        for k in range(200):
            send(c, struct.pack("<4sHHQdQ2d", b"VSCN", 1, 4, k, k * s.control_dt, 0, *ref.q_meas[k]))
            rec = read(c)
            assert len(rec) == 24 + 8 * 2 * 7
            step, _ = struct.unpack_from("<QQ", rec, 8)
            tau = struct.unpack_from("<2d", rec, 24)
            assert step == k and tau == tuple(ref.tau_cmd[k]), k
            assert struct.unpack_from("<2d", rec, 40) == tuple(ref.signals["e1_hat"][k])
        c.close()  # the simulator goes away mid-run
        c = connect()
        send(c, hello())
        assert struct.unpack_from("<4sHH", read(c))[2] == 2
        send(c, struct.pack("<4sHHQdQ2d", b"VSCN", 1, 4, 0, 0.0, 0, *ref.q_meas[0]))
        assert struct.unpack_from("<2d", read(c), 24) == tuple(ref.tau_cmd[0])  # a fresh session from step 0
        send(c, struct.pack("<4sHHQdQ3d", b"VSCN", 1, 4, 1, s.control_dt, 0, 0.0, 0.0, 0.0))  # 3 joints
        rec = read(c)
        assert struct.unpack_from("<4sHH", rec)[2] == P.ERROR and b"expected 48" in rec
        c.close()
        out, err = node.stop()
    assert "at step 200" in out and "refused a simulator: joint count 3" in err


# ------------------------------------------------------------------------------------------- a node in C

def test_a_c_node_runs_bit_for_bit_like_the_same_law_in_process(tmp_path, capsys):
    if shutil.which(os.environ.get("CC", "gcc")) is None:
        pytest.skip("no C compiler (gcc): the example C node cannot be built here")
    exe = tmp_path / "node_c"
    subprocess.run(["sh", str(ROOT / "examples" / "node_c" / "build.sh"), str(exe)], check=True, capture_output=True,
                   timeout=120)
    port = free_port()
    s = S_RAW
    proc = subprocess.Popen([str(exe), str(port), "2", repr(s.control_dt), P.scenario_hash(s).hex(), "150", "8", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "serving" in proc.stdout.readline()
        code, _, err = run_cli(["run", "oh1994_two_link", "--duration", "0.1", "--node", f"rawtcp://127.0.0.1:{port}",
                                "--out", str(tmp_path / "runs")], capsys)
        assert code == 2 and "refused the run: scenario hash differs from the C node's" in err
        res = write_node_run(s, f"rawtcp://127.0.0.1:{port}", tmp_path / "runs", record=False)
        proc.wait(timeout=20)
    finally:
        proc.kill()
        proc.communicate(timeout=10)
    b, m = load_run(res.directory)
    assert_same_run(testbed.run_controller(s, in_process_pd()), b, [])
    assert m["node_label"] == "C PD node (examples/node_c)" and np.all(b.signals["node_compute"] < 1e-3)


# -------------------------------------------------------------------------------------------------- real time

def test_drawn_round_trips_apply_each_command_from_the_first_deadline_it_meets():
    h = 1e-3
    rtt = np.random.default_rng(3).choice([2e-4, 9e-4, 1e-3, 1.5e-3, 3.2e-3, 7e-3], size=400)
    lags = delay.lags_from_round_trips(rtt, h)
    for k in range(400):  # brute force: the newest j <= k that arrived by the deadline t_k + h
        arrived = [j for j in range(k + 1) if j * h + rtt[j] <= (k + 1) * h + 1e-15]
        assert lags[k] == k - (max(arrived) if arrived else -1), k
    assert lags[0] == (0 if rtt[0] <= h else 1)


RT = ["--set", "controller.control_dt=0.001", "--duration", "0.5"]
S_RT = scenario.load("oh1994_two_link", {"controller.control_dt": 0.001, "sim.duration": 0.5})


def check_newest_or_held(user_file, traj: Trajectory) -> int:
    """Every step applied the command of step j = k - delay / h, recomputed here from the logged q_meas[j]."""
    c = testbed.load_controller(f"{user_file}:stateless", S_RT)
    h = S_RT.control_dt
    lag = np.rint(traj.signals["node_delay"][:, 0] / h).astype(int)
    for k in range(len(traj.t)):
        j = k - lag[k]
        expect = np.zeros(2) if j < 0 else c(traj.t[j], traj.q_meas[j].copy())
        assert np.array_equal(traj.tau_cmd[k], expect), (k, j)
    return int((lag > 0).sum())


@pytest.mark.slow
def test_realtime_slow_steps_are_missed_held_and_counted(user_file, tmp_path):
    address = f"ipc://{tmp_path}/rt.ipc"
    with Node(["oh1994_two_link", "--bind", address, *RT, "--controller", f"{user_file}:stateless",
               "--idle-exit", "60"], env={"VSC_TEST_SLOW": "100-104:0.0025"}):
        res = write_node_run(S_RT, address, tmp_path, mode="realtime", max_misses=1000, record=False)
        b, m = load_run(res.directory)
        missed = check_newest_or_held(user_file, b)
        assert m["node_misses"] == missed >= 5 and m["node_longest_miss_streak"] >= 3
        # a missed step waited its whole period: its node_rtt is at least h (a lower bound of the true round trip)
        assert np.all(b.signals["node_delay"][100:105] > 0) and m["node_rtt_max_s"] >= S_RT.control_dt
        assert m["node_mode"] == "realtime" and m["node_max_misses"] == 1000
        assert res.wall_time_s >= 0.45  # the wall clock paced the run: 501 steps of 1 ms
        # Its delays replayed in lockstep against the same node reproduce it bit for bit; without them, not.
        replay = write_node_run(S_RT, address, tmp_path / "replay", lags=delay.lags_from_run(res.directory, 1e-3, 501),
                                record=False)
        plain = write_node_run(S_RT, address, tmp_path / "plain", record=False)
        hist = [write_node_run(S_RT, address, tmp_path / f"hist{i}", record=False, lags=delay.lags_from_histogram(
            res.directory, 1e-3, 501, S_RT.seed)) for i in range(2)]
    r, mr = load_run(replay.directory)
    assert_same_run(b, r, [])
    assert np.array_equal(r.signals["node_delay"], b.signals["node_delay"]) and mr["node_delayed_steps"] == missed
    assert not np.array_equal(load_run(plain.directory)[0].tau_cmd, b.tau_cmd)
    # Drawn from its round-trip histogram with the scenario's seed: the same run twice, with delays applied.
    h0, h1 = (load_run(x.directory) for x in hist)
    assert_same_run(h0[0], h1[0], [])
    assert h0[1]["node_delayed_steps"] > 0 and h0[1]["node_delay_source"] == "a given delay sequence"
    check_newest_or_held(user_file, h0[0])


@pytest.mark.slow
def test_realtime_a_node_slower_than_the_period_aborts_after_the_streak(user_file, tmp_path, capsys):
    address = f"tcp://127.0.0.1:{free_port()}"
    with Node(["oh1994_two_link", "--bind", address, *RT, "--controller", f"{user_file}:stateless",
               "--idle-exit", "60"], env={"VSC_TEST_SLOW": "50-500:0.003"}):
        code, _, err = run_cli(["run", "oh1994_two_link", *RT, "--node", address, "--mode", "realtime", "--out",
                                str(tmp_path / "runs")], capsys)
    assert code == 2 and err.count("\n") == 1, err
    assert "real-time run aborted at step" in err and "after 20 consecutive missed deadlines (--max-misses 20)" in err
    assert "round trip p50" in err and "period 1 ms" in err
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())
