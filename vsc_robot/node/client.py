"""The simulator's side of a node: a controller object that forwards each step to a node process.

:class:`NodeController` follows the loop's controller protocol (:mod:`vsc_robot.controller`), so
:func:`vsc_robot.simulate.simulate` runs it unchanged; ``vsc-robot run SCENARIO --node ADDRESS``
writes its run with :func:`write_node_run`. Per control step k:

* **lockstep** (default): send SENSOR k (step, t_k, q_meas_k, send time), wait for COMMAND k and
  return its torque. The simulator owns the clock, so the run is bit for bit the in-process run of
  the same controller. A node that does not answer within the watchdog (:data:`DEFAULT_WATCHDOG_S`)
  ends the run with one line naming the step.
* **realtime**: step k starts at the wall-clock tick T0 + k h. Send SENSOR k, then wait until the
  deadline T0 + (k + 1) h for COMMAND k. On time: its torque drives the plant over period k. A miss:
  the newest command that has arrived (a late one of an earlier step) is applied, or the last
  torque is held (zero before any command); ``max_misses`` consecutive misses (libfranka's 20 by
  default) abort the run with the step and the figures. The simulated period k always starts at
  t_k: an on-time command acts from t_k (the node's latency inside the period is not simulated),
  a late or held one is older by ``node_delay = (k - j) h`` for the command of step j. A step the
  simulator itself starts more than a quarter period late (a pause of its own: Python, the OS) moves
  the schedule instead of charging the node (counted as ``node_sim_late_steps``).

Every step logs three signals (each the same for every joint): ``node_rtt`` (s: send of SENSOR k to
arrival of COMMAND k; for a missed step the time waited until the deadline, a lower bound),
``node_compute`` (s: the node's own compute time for the applied command) and ``node_delay`` (s: the
applied command's age in simulated time, 0 when on time). The run's metrics get ``node_*`` figures:
round trip p50 / p99 / max, compute p50 / p99 / max, misses and the longest streak of misses.

Torques are bounded where every controller's are: the actuator's ``plant.torque_limit`` (MuJoCo's
ctrlrange; the log's ``tau`` is what was applied) after the slew limit; a non-finite torque, a
wrong step number, a wrong record length (another joint count) or garbage is a :class:`NodeError`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from vsc_robot.errors import ControllerError, ScenarioError
from vsc_robot.node import channel as channel_mod
from vsc_robot.node import protocol as P
from vsc_robot.node.server import RESERVED_SIGNALS

#: Longest wait for the handshake and, in lockstep, for each step's command, s.
DEFAULT_WATCHDOG_S = 5.0
#: Consecutive missed deadlines that abort a real-time run (libfranka's limit at 1 kHz).
DEFAULT_MAX_MISSES = 20
#: Sleep until this close to a real-time tick, then spin (time.sleep overshoots by ~0.1 ms; a longer spin takes
#: the CPU a node on the same host needs), s.
SPIN_S = 1e-4
#: A real-time step the simulator starts later than this fraction of a period after its tick moves the
#: schedule (the simulator's lateness, counted as ``node_sim_late_steps``, is not charged to the node).
LATE_SLACK = 0.25

NODE_SIGNAL_INFO = {
    "node_rtt": ("round trip: SENSOR k sent to COMMAND k received (missed step: time waited, a lower bound)", "s"),
    "node_compute": ("the node's compute time of the applied command", "s"),
    "node_delay": ("age of the applied command in simulated time, (k - j) h for the command of step j", "s"),
}


class NodeError(ControllerError):
    """A node broke the protocol, stalled, went away, refused the run, or missed too many deadlines."""


class NodeController:
    """A controller whose torques come from a node process (see the module docstring).

    Args:
        address: The node's address (:mod:`vsc_robot.node.channel` schemes).
        s: The run's scenario (its hash, control period and horizon go into the handshake).
        n_joints: Joints of the plant.
        mode: ``"lockstep"`` or ``"realtime"``.
        watchdog_s: Longest wait for the handshake and, in lockstep, for each command, s.
        max_misses: Consecutive missed deadlines that abort a real-time run.

    Raises:
        NodeError: no node answered, or it refused the run (the message is the node's reason).
    """

    def __init__(self, address: str, s, n_joints: int, *, mode: str = "lockstep",
                 watchdog_s: float = DEFAULT_WATCHDOG_S, max_misses: int = DEFAULT_MAX_MISSES,
                 lags: np.ndarray | None = None):
        from vsc_robot.simulate import n_control_steps

        if mode not in P.MODES:
            raise ScenarioError(f"--mode {mode}: expected lockstep or realtime")
        if not (watchdog_s > 0 and np.isfinite(watchdog_s)):
            raise ScenarioError(f"--watchdog: must be > 0 s (got {watchdog_s:g})")
        if max_misses < 1:
            raise ScenarioError(f"--max-misses: must be >= 1 (got {max_misses})")
        self.address, self.mode, self.watchdog_s, self.max_misses = address, mode, float(watchdog_s), int(max_misses)
        self.scheme = channel_mod.parse_address(address)[0]
        self.n = n = int(n_joints)
        self.h = s.control_dt
        self.n_steps = n_control_steps(s.sim.duration, s.control_dt)
        self.digest = P.scenario_hash(s)
        if lags is not None:
            if mode != "lockstep":
                raise ScenarioError("--replay-delays / --delay-histogram: a lockstep run's option (real time has "
                                    "its own delays)")
            lags = np.asarray(lags, np.int64)
            if lags.shape != (self.n_steps,):
                raise ScenarioError(f"delay sequence of {lags.shape[0]} steps for a run of {self.n_steps}")
        self.lags = lags
        self.delay_source = "realtime" if mode == "realtime" else "none"
        try:
            self.channel = channel_mod.connect(address, self.watchdog_s)
        except channel_mod.ChannelClosed as exc:
            raise NodeError(f"node {address}: {exc}") from None
        try:
            self.welcome = self._handshake()
        except BaseException:
            self.channel.close()
            raise
        w = self.welcome
        self.m = len(w.signals)
        self.label = w.label
        self.signal_names = (*(x.name for x in w.signals), *RESERVED_SIGNALS)
        self.signal_info = {**{x.name: (x.description, x.unit) for x in w.signals}, **NODE_SIGNAL_INFO}
        self._signals = np.zeros((len(self.signal_names), n))
        self.sensor = bytearray(P.sensor_size(n))
        self.q_out = np.frombuffer(self.sensor, dtype="<f8", offset=P.SENSOR_HEAD.size)
        self.cmd_size = P.command_size(n, self.m)
        self.sent_ns = np.zeros(self.n_steps, np.int64)
        self.rtt = np.zeros(self.n_steps)
        self.compute = np.zeros(self.n_steps)
        self.delay = np.zeros(self.n_steps) if lags is None else lags * self.h
        self.history = None if lags is None else np.zeros((self.n_steps, self.n * (1 + self.m)))
        self.compute_hist = None if lags is None else np.zeros(self.n_steps, np.int64)
        self.missed = np.zeros(self.n_steps, bool)
        self.late_commands = 0
        self.sim_late_steps = 0
        self.k = 0
        self.tau = np.zeros(n)
        self.applied_step = -1
        self.streak = self.longest_streak = 0
        self.t0 = 0.0
        self.closed = False

    @property
    def signals(self) -> np.ndarray:
        """The node's signals of the applied command, then node_rtt, node_compute, node_delay, shape (rows, n)."""
        return self._signals

    # -- handshake ---------------------------------------------------------------------------------------------------

    def _handshake(self) -> P.Welcome:
        a, ch = self.address, self.channel
        wait = getattr(ch, "wait_connected", None)
        if wait is not None and not wait(self.watchdog_s):
            raise NodeError(f"node {a}: no node answered within {self.watchdog_s:g} s (--watchdog); is "
                            "`vsc-robot node ... --bind` running there?")
        try:
            ch.send(P.pack_hello(P.Hello(self.n, P.MODES[self.mode], self.h, self.n_steps, self.digest)))
            reply = ch.recv(self.watchdog_s)
        except channel_mod.ChannelClosed as exc:
            raise NodeError(f"node {a}: {exc} during the handshake") from None
        except channel_mod.FrameError as exc:
            raise NodeError(f"node {a}: garbage during the handshake: {exc}") from None
        if reply is None:
            raise NodeError(f"node {a}: no answer to the handshake within {self.watchdog_s:g} s (--watchdog); is it "
                            "serving another simulator?")
        try:
            kind = P.kind_of(reply)
            if kind == P.REFUSE:
                raise NodeError(f"node {a} refused the run: {P.unpack_refuse(reply)[1]}")
            if kind == P.ERROR:
                raise NodeError(f"node {a}: {P.unpack_error(reply)[1]}")
            w = P.unpack_welcome(reply)
        except P.ProtocolError as exc:
            raise NodeError(f"node {a}: garbage instead of WELCOME: {exc}") from None
        if P.version_of(reply) != P.VERSION:
            raise NodeError(f"node {a} speaks protocol version {P.version_of(reply)}; this simulator {P.VERSION}")
        if w.n_joints != self.n:
            raise NodeError(f"node {a} serves {w.n_joints} joints; the run's arm has {self.n}")
        if w.control_dt != self.h:
            raise NodeError(f"node {a} runs at h = {w.control_dt:g} s; the run at {self.h:g} s")
        if w.scenario_hash != self.digest:
            raise NodeError(f"node {a} serves scenario hash {w.scenario_hash.hex()[:12]}, the run's is "
                            f"{self.digest.hex()[:12]}: run both with the same scenario file and --set overrides")
        for x in w.signals:
            if not x.name.isidentifier() or x.name in RESERVED_SIGNALS:
                raise NodeError(f"node {a}: signal name {x.name!r} is not an identifier or is reserved")
        return w

    # -- per step ----------------------------------------------------------------------------------------------------

    def reset(self, t0: float = 0.0, q_meas0: np.ndarray | None = None) -> None:
        """Called by the loop before step 0 (the node resets its controller when it receives step 0)."""
        if self.k != 0:
            raise NodeError(f"node {self.address}: a node session runs once (reset after step {self.k}); "
                            "connect a new NodeController")

    def _decode(self, record: bytes, k: int, t: float) -> tuple[int, int, np.ndarray]:
        """(step, compute_ns, body) of a COMMAND, or a NodeError naming what is wrong."""
        a = self.address
        try:
            kind = P.kind_of(record)
        except P.ProtocolError:
            raise NodeError(f"node {a} sent garbage at step {k} (t = {t:.4f} s): {P.describe(record)}, expected a "
                            f"{self.cmd_size}-byte COMMAND") from None
        if kind == P.ERROR:
            try:
                raise NodeError(f"node {a} failed at step {k} (t = {t:.4f} s): {P.unpack_error(record)[1]}")
            except P.ProtocolError:
                raise NodeError(f"node {a} sent a malformed ERROR at step {k}") from None
        if kind != P.COMMAND:
            raise NodeError(f"node {a} sent {P.describe(record)} at step {k} (t = {t:.4f} s), expected a COMMAND")
        if len(record) != self.cmd_size:
            body = len(record) - P.COMMAND_HEAD.size
            if self.m == 0 and body >= 0 and body % 8 == 0:
                raise NodeError(f"node {a} sent {body // 8} torques at step {k} (t = {t:.4f} s); the arm has "
                                f"{self.n} joints")
            raise NodeError(f"node {a} sent a {len(record)}-byte COMMAND at step {k} (t = {t:.4f} s), expected "
                            f"{self.cmd_size} ({self.n} torques + {self.m} signals x {self.n})")
        step, compute_ns = P.unpack_command_head(record)
        body = np.frombuffer(record, dtype="<f8", offset=P.COMMAND_HEAD.size)
        tau = body[:self.n]
        if not np.isfinite(tau).all():
            i = int(np.flatnonzero(~np.isfinite(tau))[0])
            raise NodeError(f"node {a} sent a non-finite torque at step {step} (joint {i + 1}: {tau[i]})")
        return step, compute_ns, body

    def _recv(self, timeout_s: float, k: int, t: float) -> bytes | None:
        try:
            return self.channel.recv(timeout_s)
        except channel_mod.ChannelClosed as exc:
            raise NodeError(f"node {self.address} went away at step {k} (t = {t:.4f} s): {exc}") from None
        except channel_mod.FrameError as exc:
            raise NodeError(f"node {self.address} sent garbage at step {k} (t = {t:.4f} s): {exc}") from None

    def _send(self, k: int, t: float) -> None:
        P.pack_sensor_into(self.sensor, k, t, time.monotonic_ns())
        self.sent_ns[k] = time.perf_counter_ns()
        try:
            self.channel.send(bytes(self.sensor))
        except channel_mod.ChannelClosed as exc:
            raise NodeError(f"node {self.address} went away at step {k} (t = {t:.4f} s): {exc}") from None

    def _apply(self, k: int, body: np.ndarray, compute_ns: int) -> None:
        self.tau[:] = body[:self.n]
        if self.m:
            self._signals[:self.m] = body[self.n:].reshape(self.m, self.n)
        self._signals[self.m + 1] = compute_ns * 1e-9

    def __call__(self, t: float, q_meas: np.ndarray) -> np.ndarray:
        """The node's torque for step k (t = k h): shape (n,), N m."""
        k = self.k
        if k >= self.n_steps:
            raise NodeError(f"node {self.address}: step {k} beyond the handshake's {self.n_steps} steps")
        self.q_out[:] = q_meas
        if self.mode == "lockstep":
            self._send(k, t)
            record = self._recv(self.watchdog_s, k, t)
            if record is None:
                raise NodeError(f"node {self.address} stalled: no command for step {k} (t = {t:.4f} s) within the "
                                f"{self.watchdog_s:g} s watchdog (--watchdog)")
            arrived = time.perf_counter_ns()
            step, compute_ns, body = self._decode(record, k, t)
            if step != k:
                raise NodeError(f"node {self.address} answered step {step} to step {k} (t = {t:.4f} s)")
            if self.lags is None:
                self._apply(k, body, compute_ns)
            else:  # the transport's delay fed back: the command of step k - lag_k (none yet: zero torque)
                self.history[k] = body
                self.compute_hist[k] = compute_ns
                j = k - int(self.lags[k])
                if j >= 0:
                    self._apply(j, self.history[j], int(self.compute_hist[j]))
                else:
                    self.tau[:] = 0.0
                    self._signals[:self.m] = 0.0
            rtt = (arrived - self.sent_ns[k]) * 1e-9
            self.compute[k] = compute_ns * 1e-9
        else:
            rtt = self._realtime_step(k, t)
        self.rtt[k] = rtt
        self._signals[self.m] = rtt
        self._signals[self.m + 2] = self.delay[k]
        self.k = k + 1
        return self.tau.copy()

    def _realtime_step(self, k: int, t: float) -> float:
        now = time.perf_counter
        if k == 0:
            self.t0 = now()
        tick = self.t0 + k * self.h
        late = now() - tick
        if late > LATE_SLACK * self.h:
            # The simulator itself started this step late (its physics, Python, a page fault, the OS): not the
            # node's miss. The schedule moves so that the node keeps a full period; counted apart.
            self.t0 += late
            tick += late
            self.sim_late_steps += 1
        left = tick - now()
        if left > SPIN_S:
            time.sleep(left - SPIN_S)
        while now() < tick:
            pass
        self._send(k, t)
        deadline = tick + self.h
        on_time = False
        newest = None
        while True:
            # At (or past) the deadline the channel is still read once without waiting: a command that has
            # arrived by the time the simulator looks is on time (a simulator that looks late is counted apart).
            record = self._recv(max(deadline - now(), 0.0), k, t)
            if record is None:
                break
            arrived = time.perf_counter_ns()
            step, compute_ns, body = self._decode(record, k, t)
            if step > k or step <= (newest[0] if newest else self.applied_step):
                raise NodeError(f"node {self.address} answered step {step} while step {k} was due (t = {t:.4f} s; "
                                f"newest before: {newest[0] if newest else self.applied_step})")
            self.compute[step] = compute_ns * 1e-9
            if step == k:
                self._apply(k, body, compute_ns)
                self.applied_step = k
                on_time = True
                self.streak = 0
                return (arrived - self.sent_ns[k]) * 1e-9
            self.late_commands += 1
            newest = (step, body.copy(), compute_ns)
        # missed: the newest late command if one arrived, else hold the last torque
        self.missed[k] = True
        if newest is not None:
            self._apply(newest[0], newest[1], newest[2])
            self.applied_step = newest[0]
        self.delay[k] = (k - self.applied_step) * self.h if self.applied_step >= 0 else (k + 1) * self.h
        self.streak += 1
        self.longest_streak = max(self.longest_streak, self.streak)
        waited = (time.perf_counter_ns() - self.sent_ns[k]) * 1e-9
        if self.streak >= self.max_misses and not on_time:
            f = self.figures(k + 1)
            raise NodeError(f"node {self.address}: real-time run aborted at step {k} (t = {t:.4f} s) after "
                            f"{self.streak} consecutive missed deadlines (--max-misses {self.max_misses}); "
                            f"{f['node_misses']} misses in {k + 1} steps, round trip p50 "
                            f"{f['node_rtt_p50_s'] * 1e3:.3f} ms, p99 {f['node_rtt_p99_s'] * 1e3:.3f} ms, "
                            f"max {f['node_rtt_max_s'] * 1e3:.3f} ms, node compute max "
                            f"{f['node_compute_max_s'] * 1e3:.3f} ms, period {self.h * 1e3:g} ms")
        return waited

    # -- after the run -----------------------------------------------------------------------------------------------

    def figures(self, steps: int | None = None) -> dict:
        """The run's node figures (flat ``node_*`` keys, SI units) over its first ``steps`` steps."""
        k = self.k if steps is None else steps
        rtt, comp = self.rtt[:k], self.compute[:k]
        pct = (lambda x, p: float(np.percentile(x, p)) if x.size else None)
        return {"node_address": self.address, "node_transport": self.scheme, "node_mode": self.mode,
                "node_label": self.label, "node_steps": int(k), "node_watchdog_s": self.watchdog_s,
                "node_rtt_p50_s": pct(rtt, 50), "node_rtt_p99_s": pct(rtt, 99),
                "node_rtt_max_s": float(rtt.max()) if k else None,
                "node_compute_p50_s": pct(comp, 50), "node_compute_p99_s": pct(comp, 99),
                "node_compute_max_s": float(comp.max()) if k else None,
                "node_misses": int(self.missed[:k].sum()), "node_longest_miss_streak": int(self.longest_streak),
                "node_max_misses": self.max_misses if self.mode == "realtime" else None,
                "node_late_commands": int(self.late_commands),
                "node_sim_late_steps": int(self.sim_late_steps) if self.mode == "realtime" else None,
                "node_delay_source": self.delay_source,
                "node_delay_mean_s": float(self.delay[:k].mean()) if k else None,
                "node_delayed_steps": int((self.delay[:k] > 0).sum())}

    def close(self, status: int = 0) -> None:
        """Tells the node the session is over (BYE) and closes the channel."""
        if self.closed:
            return
        self.closed = True
        try:
            getattr(self.channel, "send_nowait", self.channel.send)(P.pack_bye(self.k, status))
        except (channel_mod.ChannelClosed, OSError):
            pass
        if self.scheme in ("tcp", "ipc"):
            time.sleep(0.01)  # LINGER 0: give the BYE a moment on the wire
        self.channel.close()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *_):
        self.close(0 if exc_type is None else 1)


def format_figures(m: dict) -> str:
    """The line ``vsc-robot run --node`` prints: round trip, compute, misses."""
    ms = (lambda v: "-" if v is None else f"{v * 1e3:.3f}")
    line = (f"node {m['node_address']} ({m['node_mode']}, {m['node_transport']}): round trip p50 "
            f"{ms(m['node_rtt_p50_s'])} ms, p99 {ms(m['node_rtt_p99_s'])} ms, max {ms(m['node_rtt_max_s'])} ms; "
            f"node compute p50 {ms(m['node_compute_p50_s'])} ms, max {ms(m['node_compute_max_s'])} ms")
    if m["node_mode"] == "realtime":
        line += (f"; misses {m['node_misses']} of {m['node_steps']} (longest streak {m['node_longest_miss_streak']}, "
                 f"limit {m['node_max_misses']}), late commands {m['node_late_commands']}; simulator late "
                 f"{m['node_sim_late_steps']} steps")
    elif m.get("node_delay_source") not in (None, "none"):
        line += (f"; delays fed back ({m['node_delay_source']}): {m['node_delayed_steps']} of {m['node_steps']} steps "
                 f"applied late, mean delay {ms(m['node_delay_mean_s'])} ms")
    return line


def write_node_run(s, address: str, out_root: str | Path, *, name: str | None = None, mode: str = "lockstep",
                   watchdog_s: float = DEFAULT_WATCHDOG_S, max_misses: int = DEFAULT_MAX_MISSES, record: bool = True,
                   keep_trajectory: bool = True, lags: np.ndarray | None = None, delay_source: str | None = None):
    """Runs scenario ``s`` against the node at ``address`` and writes the run directory, atomically.

    The directory is a run's (scenario.json, metrics.json with the ``node_*`` figures, trajectory.npz
    with the node signals, recording.rrd) plus ``controller.json`` naming the node. A node error
    (stall, death, garbage, refusal, too many misses) raises :class:`NodeError` and writes nothing; a
    diverged run writes ``failed.json`` like any run.

    ``lags`` (lockstep only; :mod:`vsc_robot.node.delay`) applies at step k the command of step
    k - lags[k], the transport's delay fed back; ``delay_source`` says where it came from.

    Returns:
        The :class:`vsc_robot.run.RunResult`.
    """
    from vsc_robot import build as build_mod
    from vsc_robot import metrics as metrics_mod
    from vsc_robot import outputs, preflight
    from vsc_robot.errors import SimulationDiverged
    from vsc_robot.run import RunResult, check_not_reserved, run_name, write_recording
    from vsc_robot.simulate import simulate

    name = name or run_name(s, {"node": mode})
    check_not_reserved(name)
    preflight.check_memory(s.sim.duration, s.control_dt, len(s.initial.e0) // 2 or 1)
    rig = build_mod.build_rig(s)
    preflight.check_run(out_root, name, s.sim.duration, s.control_dt, rig.plant.n_joints)
    node = NodeController(address, s, rig.plant.n_joints, mode=mode, watchdog_s=watchdog_s, max_misses=max_misses,
                          lags=lags)
    if lags is not None:
        node.delay_source = delay_source or "a given delay sequence"
    w = node.welcome
    info = {"controller": w.label, "estimator": w.estimator or None, "law": w.law or None, "reads_true_state": False,
            "node": address, "node_mode": mode}
    t0 = time.perf_counter()
    status = 1
    try:
        outcome = simulate(rig.plant, node, q0=rig.q0, qd0=rig.qd0, duration=s.sim.duration, control_dt=s.control_dt,
                           sensor=rig.sensor, ref=rig.ref, slew_limit=s.actuator.slew_limit or None,
                           max_abs_velocity=s.sim.max_abs_velocity, info=info)
        status = 0
    except SimulationDiverged as exc:
        outcome = exc
    except ControllerError as exc:
        if isinstance(exc.__cause__, NodeError):  # the loop wraps what a controller raises: the node's own line
            raise exc.__cause__ from None
        raise
    finally:
        node.close(status)
    wall = time.perf_counter() - t0
    figures = node.figures()
    provenance = {"node": address, "transport": node.scheme, "mode": mode, "label": w.label,
                  "estimator": w.estimator or None, "law": w.law or None, "scenario_hash": node.digest.hex(),
                  "watchdog_s": node.watchdog_s, "max_misses": node.max_misses if mode == "realtime" else None}
    final = Path(out_root) / name
    # As vsc_robot.run.write_run, with the node's figures merged into metrics.json.
    with outputs.atomic_dir(out_root, name) as tmp:
        (tmp / "scenario.json").write_text(json.dumps(s.to_dict(), indent=2))
        (tmp / "controller.json").write_text(json.dumps(provenance, indent=2))
        if isinstance(outcome, SimulationDiverged):
            (tmp / "failed.json").write_text(json.dumps({"name": name, "status": "failed", "reason": str(outcome),
                                                         **figures}, indent=2))
            return RunResult(name, "failed", str(outcome), {}, final, wall, 0)
        m = {**metrics_mod.compute(outcome, s), **figures}
        if keep_trajectory:
            outcome.save(tmp / "trajectory.npz")
        if record:
            with outputs.recording_errors(final / "recording.rrd"):
                write_recording(tmp / "recording.rrd", rig, outcome, name)
        (tmp / "metrics.json").write_text(json.dumps(m, indent=2))
    return RunResult(name, "ok", "", m, final, wall, len(outcome.t))


def add_run_args(p) -> None:
    """The ``--node`` options of ``vsc-robot run``."""
    p.add_argument("--node", metavar="ADDRESS",
                   help="simulate against a controller node (vsc-robot node SCENARIO --bind ADDRESS) instead of the "
                        "in-process controller; the run goes to runs/<scenario>__node=<mode>")
    p.add_argument("--mode", choices=tuple(P.MODES), default="lockstep",
                   help="with --node: lockstep (default; the simulator owns the clock, bit for bit the in-process run) "
                        "or realtime (paced to the wall clock; a late command is dropped and the last torque held)")
    p.add_argument("--watchdog", type=float, default=DEFAULT_WATCHDOG_S, metavar="SECONDS",
                   help=f"with --node: longest wait for the node's handshake and, in lockstep, each command "
                        f"(default {DEFAULT_WATCHDOG_S:g} s)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--replay-delays", metavar="RUN_DIR",
                   help="with --node (lockstep): apply each step's command as late as a recorded run's node_delay says "
                        "(a real-time run's record: reproduces it bit for bit)")
    g.add_argument("--delay-histogram", metavar="RUN_DIR",
                   help="with --node (lockstep): draw each command's round trip from a run's node_rtt record, with the "
                        "scenario's seed; a command is applied from the first deadline it meets")
    p.add_argument("--max-misses", type=int, default=DEFAULT_MAX_MISSES, metavar="N",
                   help=f"with --node --mode realtime: consecutive missed deadlines that abort the run (default "
                        f"{DEFAULT_MAX_MISSES}, libfranka's)")


def cmd_run_node(args, s, ov: dict, prepare_out, format_summary) -> int:
    """``vsc-robot run --node``: runs against the node, prints the run's summary and the node's figures.

    ``prepare_out`` and ``format_summary`` are the command line's (passed in: this module never imports it).
    Returns the exit code (0 ok, 1 diverged; a node error raises NodeError: one line, exit 2).
    """
    import sys

    from vsc_robot.run import run_name

    if getattr(args, "controller", None):
        raise ScenarioError("--node and --controller: give one (the node serves the controller: vsc-robot node "
                            "SCENARIO --bind ADDRESS --controller FILE.py:NAME)")
    from vsc_robot.node import delay
    from vsc_robot.simulate import n_control_steps

    channel_mod.parse_address(args.node)
    lags, source, tag = None, None, {}
    replay, hist = getattr(args, "replay_delays", None), getattr(args, "delay_histogram", None)
    if (replay or hist) and args.mode != "lockstep":
        raise ScenarioError("--replay-delays / --delay-histogram: with --mode lockstep only (real time has its own "
                            "delays)")
    n_steps = n_control_steps(s.sim.duration, s.control_dt)
    if replay:
        lags, source, tag = delay.lags_from_run(replay, s.control_dt, n_steps), f"replay {replay}", {"delays": "replay"}
    elif hist:
        lags = delay.lags_from_histogram(hist, s.control_dt, n_steps, s.seed)
        source, tag = f"histogram of {hist}, seed {s.seed}", {"delays": "histogram"}
    name = run_name(s, {**ov, "node": args.mode, **tag})
    prepare_out(args.out)
    res = write_node_run(s, args.node, args.out, name=name, mode=args.mode, watchdog_s=args.watchdog,
                         max_misses=args.max_misses, record=not args.no_recording, lags=lags, delay_source=source)
    if res.status != "ok":
        print(f"run {name}: FAILED: {res.reason}", file=sys.stderr)
        return 1
    print(format_summary(name, s, res.metrics, res.n_steps, res.wall_time_s))
    print(format_figures(res.metrics))
    print(f"wrote {res.directory}/")
    return 0
