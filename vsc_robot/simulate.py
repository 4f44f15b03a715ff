"""The closed loop: sensor, controller, actuator, physics step, control period, zero-order hold.

Like dm_control's ``Environment.step``, the loop only orchestrates. Per control step k:

    q_meas_k = sensor(q(t_k))                         (vsc_robot.sensor: delay, bias, noise, quantization)
    tau_cmd  = controller(t_k, q_meas_k)              (built-in composition: compiled; else Python)
    ctrl     = actuator(tau_cmd)                       (slew limit; MuJoCo adds its limits and lag)
    plant    : n_substeps physics steps with ctrl held (zero-order hold)

and copies state and signals into preallocated arrays. Nothing logged feeds back into the
simulation. The built-in composition runs as one compiled call per step (:func:`_lockstep`: the law's
torque, the log row, the actuator, the plant's physics steps and the next step's sensor, estimator and
evaluation point) and two Pinocchio calls for the nominal terms between two such calls (crba and rnea; the
kernel takes g0 from crba's momentum matrix: :class:`vsc_robot.nominal.TermViews`); any other
controller follows the protocol of :mod:`vsc_robot.controller`, its returned torque is what the plant
gets, and the rest of its step is one compiled call too (:func:`_protocol_step`).

The compiled calls take their arrays as one table of addresses (:func:`address_table`; numba's
unboxing costs ~0.05 us per array argument) and step the plant with MuJoCo's C ``mj_step`` through its
address (:func:`vsc_robot.plant.c_step`), the same function the bindings call; where its address cannot
be found the plant is stepped from Python instead (same trajectories, tested). The log is preallocated for
the whole run, (rows, steps, n) float64, and written in place: memory for speed (and the trajectory keeps
its rows as views).

The plant's true velocity goes to a controller only when its estimator is ``true_velocity``
(``Composition.reads_true_state``): the ideal sensor, not a realizable controller (and not an upper
bound on accuracy: an estimate can track better).
"""

from __future__ import annotations

import math
from pathlib import Path

import numba
import numpy as np

from vsc_robot import jit
from vsc_robot import sensor as sensor_mod
from vsc_robot.controller import BUS, Composition, CompositionBatch, step_post, step_pre
from vsc_robot.errors import ControllerError, SimulationDiverged
from vsc_robot.layout import rows
from vsc_robot.plant import BatchPlant, Plant
from vsc_robot.trajectory import Trajectory

#: Rows of a loop's log (per step, each of n joints), before the controller's named signals.
LOG = rows("LogRows", "q", "qd", "q_meas", "tau_cmd", "tau")
#: The actuator block's rows: the largest torque change per control period (inf = no slew limit), the last output.
ACTUATOR = rows("ActuatorRows", "max_step", "tau_prev")


def substeps(control_dt: float, physics_dt: float) -> int:
    """Physics steps per control period; raises unless control_dt is a whole multiple."""
    ratio = control_dt / physics_dt
    k = int(round(ratio))
    if k < 1 or abs(ratio - k) > 1e-9 * max(1.0, ratio):
        raise ValueError(f"controller.control_dt = {control_dt:g} s must be a whole multiple of "
                         f"plant.physics_dt = {physics_dt:g} s")
    return k


def n_control_steps(duration: float, control_dt: float) -> int:
    """Control steps of a run: t_k = k h for k = 0..floor(T/h)."""
    return int(np.floor(duration / control_dt + 1e-9)) + 1


def actuator_block(n: int, control_dt: float, slew_limit=None) -> np.ndarray:
    """The actuator block's rows for n joints: slew limit (N m/s per joint or one value; None/0 = none)."""
    act = np.zeros((len(ACTUATOR), n))
    s = np.zeros(n) if slew_limit is None else np.broadcast_to(np.asarray(slew_limit, float).reshape(-1), (n,))
    act[ACTUATOR.max_step] = np.where(s > 0, s * control_dt, np.inf)
    return act


@numba.njit(cache=True, nogil=True, inline="always")
def _copy_rows(block, log, k, row):
    """log[row:row + len(block), k] = block; returns the next free row."""
    for r in range(block.shape[0]):
        for i in range(block.shape[1]):
            log[row + r, k, i] = block[r, i]
    return row + block.shape[0]


@numba.njit(cache=True, nogil=True, inline="always")
def _record(k, qpos, qvel, q_meas, tau_cmd, tau_applied, sig_a, sig_b, sig_c, act, ctrl, log, vmax):
    """Logs step k, passes tau_cmd through the actuator block into ``ctrl``; False if the run left its sane range.

    ``log`` has shape (rows, T, n). Step k gets q, qd, q_meas, tau_cmd and the signal blocks sig_a, sig_b,
    sig_c (shape (*, n) each); step k - 1 gets the torque the actuators applied over the period that just ended
    (``tau_applied``, MuJoCo's actuator force of its last physics step; the loop fills the last row).
    The check: |qdot| <= vmax and everything finite; a failing step applies no torque. The actuator
    block's slew limit: |ctrl_k - ctrl_{k-1}| <= max_step, the first command passing unchanged.
    """
    ok = True
    n = qpos.shape[0]
    for i in range(n):
        tc = tau_cmd[i]
        if not (math.isfinite(tc) and math.isfinite(qvel[i]) and abs(qvel[i]) <= vmax):
            ok = False
        step = act[ACTUATOR.max_step, i]
        if k > 0 and step < math.inf:
            prev = act[ACTUATOR.tau_prev, i]
            out = min(max(tc, prev - step), prev + step)
        else:
            out = tc
        act[ACTUATOR.tau_prev, i] = out
        ctrl[i] = out
        log[LOG.q, k, i] = qpos[i]
        log[LOG.qd, k, i] = qvel[i]
        log[LOG.q_meas, k, i] = q_meas[i]
        log[LOG.tau_cmd, k, i] = tc
        if k > 0:
            log[LOG.tau, k - 1, i] = tau_applied[i]
    row = _copy_rows(sig_a, log, k, len(LOG))
    row = _copy_rows(sig_b, log, k, row)
    _copy_rows(sig_c, log, k, row)
    if not ok:
        for i in range(n):
            ctrl[i] = 0.0
    return ok


#: The row blocks of a run's workspace: every small per-run (rows, n) array the loop's kernels touch,
#: stacked in one float64 array so that a kernel call passes one array and its layout instead of a
#: dozen (numba's dispatch costs ~0.06 us per array argument, per step); row slices of it cost
#: nothing inside a kernel. ``est_out``, ``law_sig`` and ``est_sig`` are views into ``bus``,
#: ``law_st`` and ``est_st``. The parts' matrices (other shapes) travel as their own arguments.
WS = rows("RunWorkspace", "bus", "est_st", "law_st", "sensor_st", "history", "act", "q_meas", "qd_zero", "est_out",
          "law_sig", "est_sig")
#: Columns of the layout table: the block's first row and its row count.
LAYOUT = rows("LayoutCols", "first", "count")
_STORED = WS._fields[:WS.qd_zero + 1]


def pack_workspace(c: Composition, sensor: sensor_mod.Sensor, act: np.ndarray,
                   history_rows: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One run's workspace: (ws, lay) with copies of the composition's, sensor's and actuator's row arrays.

    Args:
        c: The composition (already reset).
        sensor: The run's sensor.
        act: The actuator block's rows.
        history_rows: Rows of the sensor's ring buffer (>= its own; a batch pads every run to the longest).

    Returns:
        ``ws`` shape (rows, n) float64 and ``lay`` shape (len(WS), 2) int64 (first row, row count per
        block). The stored blocks tile ``ws`` with no gap or overlap (asserted).
    """
    n = c.n_joints
    history = np.zeros((max(history_rows or 0, sensor.history.shape[0]), n))
    blocks = {"bus": c.bus, "est_st": c.estimator.st, "law_st": c.law.st, "sensor_st": sensor.st,
              "history": history, "act": act, "q_meas": np.zeros((1, n)), "qd_zero": np.zeros((1, n))}
    lay = np.zeros((len(WS), len(LAYOUT)), dtype=np.int64)
    first = 0
    for name in _STORED:
        lay[getattr(WS, name)] = (first, blocks[name].shape[0])
        first += blocks[name].shape[0]
    ws = np.concatenate([blocks[name] for name in _STORED], axis=0)
    assert ws.shape == (int(lay[:len(_STORED), LAYOUT.count].sum()), n)

    def view_of(field: str, base: str, lo: int, count: int) -> None:
        lay[getattr(WS, field)] = (lay[getattr(WS, base), LAYOUT.first] + lo, count)

    view_of("est_out", "bus", BUS.e1_hat, 2)
    view_of("law_sig", "law_st", _first_row(c.law), len(c.law.signals))
    view_of("est_sig", "est_st", _first_row(c.estimator), len(c.estimator.signals))
    return ws, lay


def _block_view(ws: np.ndarray, lay: np.ndarray, f: int) -> np.ndarray:
    """Python-side view of workspace block ``f`` (what :func:`_block` gives a kernel)."""
    lo = int(lay[f, LAYOUT.first])
    return ws[lo:lo + int(lay[f, LAYOUT.count])]


def _first_row(part) -> int:
    return part.module.ROWS._fields.index(part.signals[0]) if part.signals else 0


@numba.njit(cache=True, nogil=True, inline="always")
def _block(ws, lay, f):
    """Workspace block ``f``: rows [first, first + count) of ``ws``."""
    lo = lay[f, LAYOUT.first]
    return ws[lo:lo + lay[f, LAYOUT.count]]


@numba.njit(cache=True, nogil=True, inline="always")
def _sense_and_estimate(k, ws, lay, est_mat, law_mat, est_kind, law_kind, reads_true_state, qpos, qvel, ref, noise):
    """Sensor, estimator and the law's evaluation point of step k (fused: one dispatch instead of two)."""
    q_meas = _block(ws, lay, WS.q_meas)[0]
    sensor_mod.measure(k, qpos, _block(ws, lay, WS.sensor_st), noise, _block(ws, lay, WS.history), q_meas)
    qd_src = qvel if reads_true_state else _block(ws, lay, WS.qd_zero)[0]
    step_pre(k, q_meas, qd_src, ref, _block(ws, lay, WS.bus), est_kind, _block(ws, lay, WS.est_st), est_mat,
             law_kind, _block(ws, lay, WS.law_st), law_mat)


@numba.njit(cache=True, nogil=True, inline="always")
def _command_and_record(k, ws, lay, law_mat, law_kind, h0, nle, ag_t, gravity, g0, qpos, qvel, ctrl, tau_applied,
                        ref, log, vmax):
    """The law's torque of step k, the log row and the actuator command (fused); False if the run diverged."""
    bus = _block(ws, lay, WS.bus)
    step_post(k, ref, bus, law_kind, _block(ws, lay, WS.law_st), law_mat, h0, nle, ag_t, gravity, g0)
    return _record(k, qpos, qvel, _block(ws, lay, WS.q_meas)[0], bus[BUS.tau], tau_applied,
                   _block(ws, lay, WS.est_out),
                   _block(ws, lay, WS.law_sig), _block(ws, lay, WS.est_sig), _block(ws, lay, WS.act), ctrl, log, vmax)


#: The arrays of one run in the loop's address table (rows of ``tbl[r]``, see :func:`vsc_robot.jit.table_row`),
#: rebuilt inside :func:`_lockstep` without a copy: one table instead of 15 array arguments per step.
SLOT = rows("RunSlots", "ws", "lay", "est_mat", "law_mat", "h0", "nle", "ag_t", "gravity", "g0", "qpos", "qvel",
            "ctrl", "tau_applied", "ref", "noise", "log", "vmax", "state", "q_eval", "v_eval")
#: The loop's header (int64): MuJoCo's C ``mj_step`` and the model and data it steps (addresses; 0: the loop
#: steps the plant from Python), physics steps per control period, control steps of the run.
HDR = rows("LoopHeader", "mj_step", "model", "data", "n_sub", "n_steps")
#: A run's state row (int64): active (1/0), the step its check failed (-1: none).
RUN_STATE = rows("RunState", "active", "failed_at")
#: What one :func:`_lockstep` call does: the first half step of a run (sensor, estimator, evaluation point of
#: step k), the second (the law's torque of step k, the log, the actuator), or the second, the plant's control
#: period and the first half of step k + 1.
PRE, POST, POST_STEP_PRE = 0, 1, 2


@numba.njit(cache=True, nogil=True, inline="always")
def _vec(row):
    return numba.carray(jit.f64_pointer(row[jit.ADDR]), (row[jit.D0],))


@numba.njit(cache=True, nogil=True, inline="always")
def _mat(row):
    return numba.carray(jit.f64_pointer(row[jit.ADDR]), (row[jit.D0], row[jit.D1]))


@numba.njit(cache=True, nogil=True, inline="always")
def _fmat(row):
    """A column-major (d0, d1) matrix whose columns are ld apart: Pinocchio's mass matrix, or its block r of a
    model of several arms (the block's rows of a (ld, d1) column-major view starting at the block)."""
    return numba.farray(jit.f64_pointer(row[jit.ADDR]), (row[jit.LD], row[jit.D1]))[:row[jit.D0], :]


@numba.njit(cache=True, nogil=True, inline="always")
def _cube(row):
    return numba.carray(jit.f64_pointer(row[jit.ADDR]), (row[jit.D0], row[jit.D1], row[jit.D2]))


@numba.njit(cache=True, nogil=True)
def _lockstep(k, mode, tbl, hdr, est_kind, law_kind, reads_true_state):
    """One call per control step for R runs stepped together (R = 1: a single run); returns the active runs.

    ``tbl`` shape (R, len(SLOT), 4) holds each run's arrays by address (:data:`SLOT`), ``hdr`` the
    header (:data:`HDR`). Per active run r, ``mode`` POST or POST_STEP_PRE: the law's torque of step k
    from the nominal terms in its h0, nle and (from ag_t and gravity) g0 (:func:`_command_and_record`); a run
    failing its check is
    deactivated (its state row: active 0, failed_at k) and, in a batch, its velocity zeroed (a passive arm
    released from rest stays bounded, so it cannot disturb the shared simulator). POST_STEP_PRE then
    does the control period's ``n_sub`` physics steps (MuJoCo's C ``mj_step`` on the shared model, ctrl
    held: the zero-order hold) and, unless k was the last step, the first half of step k + 1; PRE does
    only the first half of step k: sensor, estimator and the law's evaluation point, left in the bus
    rows q_eval, v_eval (:func:`_sense_and_estimate`) and copied to the run's q_eval, v_eval slots (the input
    of its nominal model: its own, or its block of a model of several arms). Between two calls the caller
    refreshes each run's nominal terms there (Pinocchio). The arithmetic per run is the single run's.
    """
    R = tbl.shape[0]
    n_active = 0
    if mode != PRE:
        for r in range(R):
            t = tbl[r]
            state = numba.carray(jit.i64_pointer(t[SLOT.state, jit.ADDR]), (len(RUN_STATE),))
            if state[RUN_STATE.active] == 0:
                continue
            ws = _mat(t[SLOT.ws])
            lay = numba.carray(jit.i64_pointer(t[SLOT.lay, jit.ADDR]), (t[SLOT.lay, jit.D0], t[SLOT.lay, jit.D1]))
            qvel = _vec(t[SLOT.qvel])
            ok = _command_and_record(k, ws, lay, _mat(t[SLOT.law_mat]), law_kind, _fmat(t[SLOT.h0]), _vec(t[SLOT.nle]),
                                     _mat(t[SLOT.ag_t]), _vec(t[SLOT.gravity]), _vec(t[SLOT.g0]), _vec(t[SLOT.qpos]),
                                     qvel, _vec(t[SLOT.ctrl]), _vec(t[SLOT.tau_applied]), _cube(t[SLOT.ref]),
                                     _cube(t[SLOT.log]), _vec(t[SLOT.vmax])[0])
            if not ok:
                state[RUN_STATE.active] = 0
                state[RUN_STATE.failed_at] = k
                if R > 1:
                    for i in range(qvel.shape[0]):
                        qvel[i] = 0.0
            # Read back, not counted from ``ok``: numba's dead-code elimination (run when it inlines the parts'
            # kernels) drops stores into an array made by numba.carray that nothing reads afterwards, as it cannot
            # see that the memory is the caller's. This read keeps the stores (tests/test_batch.py checks them).
            n_active += state[RUN_STATE.active]
        if n_active == 0 or mode == POST:
            return n_active
        for _ in range(hdr[HDR.n_sub]):
            jit.call_void_pp(hdr[HDR.mj_step], hdr[HDR.model], hdr[HDR.data])
        k += 1
        if k >= hdr[HDR.n_steps]:
            return n_active
        n_active = 0
    for r in range(R):
        t = tbl[r]
        state = numba.carray(jit.i64_pointer(t[SLOT.state, jit.ADDR]), (len(RUN_STATE),))
        if state[RUN_STATE.active] == 0:
            continue
        n_active += 1
        ws = _mat(t[SLOT.ws])
        lay = numba.carray(jit.i64_pointer(t[SLOT.lay, jit.ADDR]), (t[SLOT.lay, jit.D0], t[SLOT.lay, jit.D1]))
        _sense_and_estimate(k, ws, lay, _mat(t[SLOT.est_mat]), _mat(t[SLOT.law_mat]), est_kind, law_kind,
                            reads_true_state, _vec(t[SLOT.qpos]), _vec(t[SLOT.qvel]), _cube(t[SLOT.ref]),
                            _mat(t[SLOT.noise]))
        bus = _block(ws, lay, WS.bus)
        q_eval = _vec(t[SLOT.q_eval])
        v_eval = _vec(t[SLOT.v_eval])
        for i in range(q_eval.shape[0]):
            q_eval[i] = bus[BUS.q_eval, i]
            v_eval[i] = bus[BUS.v_eval, i]
    return n_active


#: The arrays of a protocol (Python) controller's loop, by address (see :data:`SLOT`).
PSLOT = rows("ProtocolSlots", "qpos", "qvel", "q_meas", "tau_cmd", "tau_applied", "ctrl", "sensor_st", "noise",
             "history", "act", "log", "sig", "vmax")


@numba.njit(cache=True, nogil=True)
def _protocol_step(k, mode, tbl, hdr):
    """A protocol controller's loop around its call: one compiled call per step (see :func:`_lockstep`).

    PRE: the sensor's q_meas of step k. POST: the log row of step k with the controller's torque (in
    ``tau_cmd``) and signals (``sig``), the check and the actuator (:func:`_record`); returns 0 if the check
    failed (no torque applied, nothing stepped). POST_STEP_PRE then does the control period's physics steps
    (MuJoCo's C ``mj_step``) and the sensor of step k + 1 (unless k was the last). Returns 1 otherwise.
    """
    qpos = _vec(tbl[PSLOT.qpos])
    q_meas = _vec(tbl[PSLOT.q_meas])
    noise = _mat(tbl[PSLOT.noise])
    sensor_st = _mat(tbl[PSLOT.sensor_st])
    history = _mat(tbl[PSLOT.history])
    if mode != PRE:
        sig = _mat(tbl[PSLOT.sig])
        if not _record(k, qpos, _vec(tbl[PSLOT.qvel]), q_meas, _vec(tbl[PSLOT.tau_cmd]), _vec(tbl[PSLOT.tau_applied]),
                       sig, sig[:0], sig[:0], _mat(tbl[PSLOT.act]), _vec(tbl[PSLOT.ctrl]), _cube(tbl[PSLOT.log]),
                       _vec(tbl[PSLOT.vmax])[0]):
            return 0
        if mode == POST:
            return 1
        for _ in range(hdr[HDR.n_sub]):
            jit.call_void_pp(hdr[HDR.mj_step], hdr[HDR.model], hdr[HDR.data])
        k += 1
        if k >= hdr[HDR.n_steps]:
            return 1
    sensor_mod.measure(k, qpos, sensor_st, noise, history, q_meas)
    return 1


def address_table(runs: list[dict[str, np.ndarray]]) -> np.ndarray:
    """The loop's table of R runs' arrays (:data:`SLOT` names each run's dict keys), shape (R, len(SLOT), 4).

    Every array must stay alive (and in place) while a kernel uses the table; h0 is Pinocchio's column-major
    mass matrix (or a diagonal block of one), every other array C-contiguous (checked: a wrong layout would be
    read as garbage).
    """
    tbl = np.zeros((len(runs), len(SLOT), jit.TABLE_COLS), dtype=np.int64)
    for r, arrays in enumerate(runs):
        for name in SLOT._fields:
            a = arrays[name]
            ndim = {"h0": 2, "ws": 2, "lay": 2, "est_mat": 2, "law_mat": 2, "noise": 2, "ag_t": 2, "ref": 3,
                    "log": 3}.get(name, 1)
            order_ok = (a.strides[0] == a.itemsize) if name == "h0" else a.flags.c_contiguous
            want = np.int64 if name in ("lay", "state") else np.float64
            if a.ndim != ndim or a.dtype != want or not order_ok:
                raise ValueError(f"loop table: {name} of run {r} is {a.dtype} shape {a.shape} "
                                 f"(C {a.flags.c_contiguous}, F {a.flags.f_contiguous}); expected {ndim}-d {want.__name__}")
            tbl[r, getattr(SLOT, name)] = jit.table_row(a)
    return tbl


def loop_header(plant, n_sub: int, n_steps: int) -> np.ndarray:
    """The loop's header (:data:`HDR`) for ``plant`` (a Plant or BatchPlant); mj_step 0 if not found."""
    addr = plant.c_step() or (0, 0, 0)
    return np.array([*addr, n_sub, n_steps], dtype=np.int64)


def _compiled(kernel, *args):
    """The compiled entry point of ``kernel`` for these arguments, the part kinds as literals
    (:func:`vsc_robot.jit.compile_for`)."""
    return jit.compile_for(kernel, *args)


def simulate(plant: Plant, controller, *, q0: np.ndarray, qd0: np.ndarray, duration: float, control_dt: float,
             sensor: sensor_mod.Sensor | None = None, ref: np.ndarray | None = None, slew_limit=None,
             max_abs_velocity: float = 1e3, info: dict | None = None) -> Trajectory:
    """Runs the closed loop from (q0, qd0) for ``duration`` seconds.

    Args:
        plant: The true plant (its state is reset here).
        controller: A :class:`~vsc_robot.controller.Composition` (compiled path; already reset), or any
            controller following the protocol of :mod:`vsc_robot.controller` (``reset(t0, q_meas0)`` is
            called here if it has one).
        q0: Initial joint angles, shape (n,), rad.
        qd0: Initial joint velocities, shape (n,), rad/s.
        duration: Horizon T, s.
        control_dt: Control period, s (a whole multiple of the physics step).
        sensor: The position sensor (None: q_meas = q).
        ref: The desired path at the control instants, shape (n_steps, 3, n), for the trajectory and the
            metrics (a Composition brings its own; None with another controller: zeros).
        slew_limit: Actuator slew limit, N m/s (one value or per joint; None = none).
        max_abs_velocity: Divergence guard on |qdot|, rad/s.
        info: Extra entries for ``Trajectory.info``.

    Returns:
        The trajectory, one row per control step at t_k = k h, k = 0..floor(T/h).

    Raises:
        SimulationDiverged: a state left its sane range (time and reason in the message).
        ControllerError: a protocol controller returned a torque of the wrong shape or a non-finite one.
    """
    n_sub = substeps(control_dt, plant.dt)
    n_steps = n_control_steps(duration, control_dt)
    n = plant.n_joints
    sensor = sensor or sensor_mod.make(n, n_steps)
    builtin = isinstance(controller, Composition)
    if builtin:
        ref = controller.ref
    if ref is None:
        ref = np.zeros((n_steps, 3, n))
    if ref.shape[0] < n_steps:
        raise ValueError(f"simulate: the path table has {ref.shape[0]} steps, the run {n_steps}")
    plant.reset(q0, qd0)
    qpos, qvel, ctrl, tau_applied = plant.qpos, plant.qvel, plant.ctrl, plant.tau_applied
    advance = plant.stepper(n_sub)
    act = actuator_block(n, control_dt, slew_limit)
    vmax = float(max_abs_velocity)
    q_meas = np.zeros(n)
    sst, noise, hist = sensor.st, sensor.noise, sensor.history
    if builtin:
        c = controller
        names = c.signal_names
        log = np.empty((len(LOG) + len(names), n_steps, n))
        est, law = c.estimator, c.law
        ws, lay = pack_workspace(c, sensor, act)
        ek, lk, true_state = est.code, law.code, c.reads_true_state
        est_mat, law_mat = est.mat, law.mat
        terms = c.terms
        state = np.array([[1, -1]], dtype=np.int64)
        arrays = [{"ws": ws, "lay": lay, "est_mat": est_mat, "law_mat": law_mat, "h0": terms.h0, "nle": terms.nle,
                   "ag_t": terms.ag_t, "gravity": terms.gravity, "g0": terms.g0, "qpos": qpos, "qvel": qvel,
                   "ctrl": ctrl, "tau_applied": tau_applied, "ref": ref, "noise": noise, "log": log,
                   "vmax": np.array([vmax]), "state": state[0], "q_eval": terms.q, "v_eval": terms.v}]
        tbl = address_table(arrays)  # ``arrays`` keeps every array the table points to alive until the return
        hdr = loop_header(plant, n_sub, n_steps)
        kern = _compiled(_lockstep, 0, PRE, tbl, hdr, ek, lk, true_state)
        kern(0, PRE, tbl, hdr, ek, lk, true_state)
        in_c = bool(hdr[HDR.mj_step])
        nominal_calls = terms.calls
        for k in range(n_steps):
            for call in nominal_calls:
                call()
            if not kern(k, POST_STEP_PRE if in_c else POST, tbl, hdr, ek, lk, true_state):
                raise SimulationDiverged(divergence_reason(k, k * control_dt, log[LOG.qd, k], log[LOG.tau_cmd, k],
                                                           vmax))
            if not in_c:  # the plant stepped from Python: the same mj_step, one call more per step
                advance()
                if k + 1 < n_steps:
                    kern(k + 1, PRE, tbl, hdr, ek, lk, true_state)
        log[LOG.tau, n_steps - 1] = tau_applied
        info = {"controller": c.label, "estimator": est.kind, "law": law.kind,
                "reads_true_state": c.reads_true_state, **(info or {})}
        return to_trajectory(np.arange(n_steps) * control_dt, log, ref, names, c.signal_info, info)
    # The protocol path: any controller, in Python.
    names, signal_info = protocol_signals(controller)
    log = np.empty((len(LOG) + len(names), n_steps, n))
    tau_cmd = np.zeros(n)
    sig = np.zeros((len(names), n))
    arrays = {"qpos": qpos, "qvel": qvel, "q_meas": q_meas, "tau_cmd": tau_cmd, "tau_applied": tau_applied,
              "ctrl": ctrl, "sensor_st": sst, "noise": noise, "history": hist, "act": act, "log": log, "sig": sig,
              "vmax": np.array([vmax])}
    tbl = np.array([jit.table_row(arrays[name]) for name in PSLOT._fields], dtype=np.int64)  # ``arrays``: alive
    hdr = loop_header(plant, n_sub, n_steps)
    kern = _compiled(_protocol_step, 0, PRE, tbl, hdr)
    in_c = bool(hdr[HDR.mj_step])
    mode = POST_STEP_PRE if in_c else POST
    kern(0, PRE, tbl, hdr)
    reset = getattr(controller, "reset", None)
    if callable(reset):
        try:
            reset(0.0, q_meas.copy())
        except SystemExit as exc:  # sys.exit() in the user's code is its failure, not the end of the program
            raise ControllerError(f"controller's reset called sys.exit({exc.code!r})") from None
        except Exception as exc:  # noqa: BLE001 - the user's code: one named error, the original chained
            raise ControllerError(f"controller's reset raised {raised(exc)}") from exc
    shape, f64, ndarray = (n,), np.float64, np.ndarray
    for k in range(n_steps):
        t = k * control_dt
        try:
            out = controller(t, q_meas.copy())  # a copy: the controller cannot alter the sensor's output
        except SystemExit as exc:
            raise ControllerError(f"controller called sys.exit({exc.code!r}) at t = {t:.4f} s") from None
        except Exception as exc:  # noqa: BLE001 - as above; a try costs nothing until it catches
            raise ControllerError(f"controller raised {raised(exc)} at t = {t:.4f} s") from exc
        # A float64 array of shape (n,) is copied as it is (its finiteness is checked in the kernel); anything
        # else goes through the full check, which names what is wrong.
        if type(out) is ndarray and out.shape == shape and out.dtype == f64:
            tau_cmd[:] = out
        else:
            tau_cmd[:] = checked_torque(out, n, t)
        if names:
            sig[:] = protocol_signal_values(controller, names, n, t)
        if not kern(k, mode, tbl, hdr):
            checked_torque(out, n, t)  # a non-finite torque is the controller's error, named as such
            raise SimulationDiverged(divergence_reason(k, t, log[LOG.qd, k], log[LOG.tau_cmd, k], vmax))
        if not in_c:
            advance()
            if k + 1 < n_steps:
                kern(k + 1, PRE, tbl, hdr)
    log[LOG.tau, n_steps - 1] = tau_applied
    label = getattr(controller, "label", None) or f"user controller {_name_of(controller)}"
    info = {"controller": label, "estimator": None, "law": None, "reads_true_state": False, **(info or {})}
    return to_trajectory(np.arange(n_steps) * control_dt, log, ref[:n_steps], names, signal_info, info)


def protocol_signals(controller) -> tuple[tuple[str, ...], dict]:
    """A protocol controller's ``signal_names`` and ``signal_info``, checked (ControllerError naming the attribute):
    names a list of distinct identifiers-like strings, info a mapping name -> (description, unit)."""
    names = getattr(controller, "signal_names", ())
    if isinstance(names, (str, bytes)) or not isinstance(names, (list, tuple)) or not all(
            isinstance(x, str) and x and x.isprintable() and len(x) <= 64 for x in names) or len(set(names)) != len(names):
        raise ControllerError(f"controller.signal_names: must be a list of distinct names (strings of 1 to 64 "
                              f"characters), got {type(names).__name__} {str(names)[:60]!r}")
    info = getattr(controller, "signal_info", {}) or {}
    if not isinstance(info, dict) or not all(
            isinstance(k, str) and isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, str) for x in v)
            for k, v in info.items()):
        raise ControllerError(f"controller.signal_info: must map a signal name to (description, unit), got "
                              f"{type(info).__name__} {str(info)[:60]!r}")
    # ``signals`` itself is read after each call (protocol_signal_values): a controller may create it in its
    # first __call__ (the README's example does), so its absence before the run is no error.
    return tuple(names), dict(info)


def protocol_signal_values(controller, names: tuple[str, ...], n: int, t: float) -> np.ndarray:
    """The controller's ``signals`` as shape (len(names), n), or a ControllerError naming what is wrong."""
    try:
        return np.asarray(controller.signals, float).reshape(len(names), n)
    except Exception as exc:  # noqa: BLE001 - the user's object (a str, a wrong shape, an __array__ that raises)
        if not hasattr(controller, "signals"):
            raise ControllerError(f"controller.signals: missing at t = {t:.4f} s; a controller with signal_names "
                                  f"{list(names)[:4]} must set signals, numbers of shape ({len(names)}, {n})") from None
        raise ControllerError(f"controller.signals at t = {t:.4f} s: expected numbers of shape ({len(names)}, {n}) "
                              f"(one row per signal name), got {type(getattr(controller, 'signals', None)).__name__} "
                              f"({type(exc).__name__})") from None


def raised(exc: BaseException) -> str:
    """``Type: message (file:line)`` of an exception, the line being the innermost frame outside this package."""
    import traceback

    where = ""
    pkg = str(Path(__file__).resolve().parent)
    for frame in reversed(traceback.extract_tb(exc.__traceback__)):
        if not str(Path(frame.filename).resolve()).startswith(pkg):
            where = f" ({Path(frame.filename).name}:{frame.lineno})"
            break
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}{': ' + text[0] if text else ''}{where}"


def _name_of(controller) -> str:
    return getattr(controller, "__name__", None) or type(controller).__name__


def checked_torque(value, n: int, t: float, what: str = "controller returned a torque",
                   nonfinite: str = "controller returned a non-finite torque") -> np.ndarray:
    """``value`` as a float64 torque vector of shape (n,), or a one-line ControllerError naming what is wrong.

    Args:
        value: What the controller (or an agent, for the environment) gave.
        n: Joints.
        t: Time, s (named in the message).
        what: How the message names the value, e.g. ``"TrackingEnv.step: action"``.
        nonfinite: How it names a non-finite one.
    """
    try:
        tau = np.asarray(value, dtype=np.float64)
    except Exception as exc:  # noqa: BLE001 - TypeError, ValueError, or whatever the user's __array__ raises
        raise ControllerError(f"{what} of type {type(value).__name__} at t = {t:.4f} s; expected a torque array "
                              f"of shape ({n},), N m (converting it raised {type(exc).__name__})") from None
    if tau.shape != (n,):
        raise ControllerError(f"{what} of shape {tau.shape} at t = {t:.4f} s; expected ({n},) (one torque per "
                              "joint, N m)")
    if not np.isfinite(tau).all():
        bad = int(np.flatnonzero(~np.isfinite(tau))[0])
        raise ControllerError(f"{nonfinite} at t = {t:.4f} s (joint {bad + 1}: {float(tau[bad])})")
    return tau


def simulate_batch(plant: BatchPlant, controller: CompositionBatch, *, q0: np.ndarray, qd0: np.ndarray,
                   duration: float, control_dt: float, sensors: list[sensor_mod.Sensor] | None = None,
                   slew_limits: list | None = None,
                   max_abs_velocity: float | np.ndarray = 1e3) -> list[Trajectory | SimulationDiverged]:
    """Runs R closed loops in lockstep: per step one ``mj_step`` and one controller step for all.

    Each run evolves exactly as :func:`simulate` would evolve it alone (same arithmetic, independent
    trees in one model; tested bit for bit), and a run that diverges stops alone.

    Args:
        plant: The R true plants in one model.
        controller: The R compositions (reset here).
        q0: Initial joint angles, shape (R, n), rad.
        qd0: Initial joint velocities, shape (R, n), rad/s.
        duration: Horizon T, s (common).
        control_dt: Control period, s (common).
        sensors: One sensor per run (None: q_meas = q for all).
        slew_limits: One actuator slew limit per run (None entries or list: none).
        max_abs_velocity: Divergence guard on |qdot|, rad/s: one value, or one per run (shape (R,)).

    Returns:
        Per run, its trajectory or the SimulationDiverged that stopped it.
    """
    R, n = plant.n_runs, plant.n_joints
    n_sub = substeps(control_dt, plant.dt)
    n_steps = n_control_steps(duration, control_dt)
    controller.reset()
    plant.reset(q0, qd0)
    sensors = sensors or [sensor_mod.make(n, n_steps) for _ in range(R)]
    n_noise = max(s.noise.shape[0] for s in sensors)
    # Noise-free runs get zeros when another run is noisy: q + 0 = q, so each run's q_meas is its own.
    noise = np.stack([s.noise if s.noise.shape[0] == n_noise else np.zeros((n_noise, n)) for s in sensors])
    depth = max(s.history.shape[0] for s in sensors)
    packed = [pack_workspace(c, sensors[r], actuator_block(n, control_dt, None if slew_limits is None
                                                          else slew_limits[r]), history_rows=depth)
              for r, c in enumerate(controller.compositions)]
    ws, lay = np.stack([p[0] for p in packed]), packed[0][1]
    if any(not np.array_equal(p[1], lay) for p in packed):
        raise ValueError("simulate_batch: the runs' workspaces differ in layout (part kinds or joint count)")
    names = controller.signal_names
    logs = np.empty((R, len(LOG) + len(names), n_steps, n))
    ref = np.stack([c.ref for c in controller.compositions])
    est_mat, law_mat = controller.est_mat, controller.law_mat
    ek, lk, true_state = controller.est_code, controller.law_code, controller.reads_true_state
    qpos, qvel, ctrl, tau_applied = plant.qpos, plant.qvel, plant.ctrl, plant.tau_applied
    vmax = np.broadcast_to(np.asarray(max_abs_velocity, float), (R,)).copy()
    state = np.zeros((R, len(RUN_STATE)), dtype=np.int64)
    state[:, RUN_STATE.active] = 1
    state[:, RUN_STATE.failed_at] = -1
    comps = controller.compositions
    nominal = controller.nominal_terms  # per run (h0, nle, ag_t, gravity, g0, q_eval, v_eval) and the Pinocchio calls
    arrays = [{"ws": ws[r], "lay": lay, "est_mat": est_mat[r], "law_mat": law_mat[r], "h0": nominal.h0[r],
               "nle": nominal.nle[r], "ag_t": nominal.ag_t[r], "gravity": nominal.gravity[r], "g0": nominal.g0[r],
               "qpos": qpos[r], "qvel": qvel[r], "ctrl": ctrl[r],
               "tau_applied": tau_applied[r], "ref": ref[r], "noise": noise[r], "log": logs[r], "vmax": vmax[r:r + 1],
               "state": state[r], "q_eval": nominal.q_eval[r], "v_eval": nominal.v_eval[r]} for r in range(R)]
    tbl = address_table(arrays)  # ``arrays`` keeps every array the table points to alive until the return
    terms = nominal.calls
    hdr = loop_header(plant, n_sub, n_steps)
    advance = plant.stepper(n_sub)
    kern = _compiled(_lockstep, 0, PRE, tbl, hdr, ek, lk, true_state)
    kern(0, PRE, tbl, hdr, ek, lk, true_state)
    in_c = bool(hdr[HDR.mj_step])
    for k in range(n_steps):
        for call in terms:
            call()
        if not kern(k, POST_STEP_PRE if in_c else POST, tbl, hdr, ek, lk, true_state):
            break  # every run failed its check
        if not in_c:
            advance()
            if k + 1 < n_steps:
                kern(k + 1, PRE, tbl, hdr, ek, lk, true_state)
    failed_at = state[:, RUN_STATE.failed_at]
    logs[:, LOG.tau, n_steps - 1] = tau_applied
    warned = plant.simulator_warnings()
    if warned:  # MuJoCo reset its data: no run of this batch can be trusted
        raise SimulationDiverged(f"MuJoCo reported {warned} in a batch of {R} runs")
    t = np.arange(n_steps) * control_dt
    out: list[Trajectory | SimulationDiverged] = []
    for r, c in enumerate(controller.compositions):
        k = int(failed_at[r])
        if k >= 0:
            out.append(SimulationDiverged(divergence_reason(k, t[k], logs[r, LOG.qd, k], logs[r, LOG.tau_cmd, k],
                                                            vmax[r])))
            continue
        info = {"controller": c.label, "estimator": c.estimator.kind, "law": c.law.kind,
                "reads_true_state": c.reads_true_state}
        try:
            out.append(to_trajectory(t, logs[r], c.ref, names, c.signal_info, info))
        except SimulationDiverged as exc:
            out.append(exc)
    return out


def to_trajectory(t: np.ndarray, log: np.ndarray, ref: np.ndarray, names: tuple[str, ...], signal_info: dict,
                  info: dict) -> Trajectory:
    """The trajectory over a loop's log, shape (rows, T, n) (rows :data:`LOG`, then the signals ``names``: each
    row a contiguous (T, n) array the trajectory keeps without copying); raises if anything is non-finite."""
    if not np.isfinite(log).all():
        bad = int(np.argmax(~np.isfinite(log).all(axis=(0, 2))))
        raise SimulationDiverged(f"non-finite signal at t = {t[bad]:.4f} s")
    sig = {name: log[len(LOG) + i] for i, name in enumerate(names)}
    ref = ref[:len(t)]
    qd_hat = ref[:, 1] + sig["e2_hat"] if "e2_hat" in sig else sig.pop("qd_hat", None)
    return Trajectory(t=t, q=log[LOG.q], qd=log[LOG.qd], q_meas=log[LOG.q_meas], theta_d=ref[:, 0],
                      theta_d_dot=ref[:, 1], theta_d_ddot=ref[:, 2], tau_cmd=log[LOG.tau_cmd], tau=log[LOG.tau],
                      qd_hat=qd_hat, signals=sig, signal_info=signal_info, info=info)


def divergence_reason(k: int, t: float, qvel: np.ndarray, tau: np.ndarray, vmax: float) -> str:
    """Why step k failed the loop's check (|qdot| <= vmax, state and torque finite)."""
    if not (np.isfinite(qvel).all() and np.isfinite(tau).all()):
        return f"non-finite state or torque at t = {t:.4f} s (step {k})"
    peak = float(np.max(np.abs(qvel)))
    return (f"|qdot| = {peak:.3g} rad/s exceeds sim.max_abs_velocity = {vmax:g} "
            f"at t = {t:.4f} s (step {k})")
