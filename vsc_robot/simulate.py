"""The closed loop: physics step, control period, zero-order hold. Returns a Trajectory.

Like dm_control's ``Environment.step``, the loop only orchestrates: it reads
the plant's positions, hands them (with time) to the controller, holds the
returned torque over ``n_substeps`` physics steps, and copies signals into
preallocated arrays. Nothing logged feeds back into the simulation.
"""

from __future__ import annotations

import math
from typing import Callable

import numba
import numpy as np

from vsc_robot.controller import SIGNALS, SlidingModeBatch
from vsc_robot.errors import SimulationDiverged
from vsc_robot.plant import BatchPlant, Plant
from vsc_robot.trajectory import Trajectory

_TAU = SIGNALS.index("tau")  # the torque's row in the signal buffer (2 + _TAU in a log row)


def substeps(control_dt: float, physics_dt: float) -> int:
    """Physics steps per control period; raises unless control_dt is a whole multiple."""
    ratio = control_dt / physics_dt
    k = int(round(ratio))
    if k < 1 or abs(ratio - k) > 1e-9 * max(1.0, ratio):
        raise ValueError(f"controller.control_dt = {control_dt:g} s must be a whole multiple of "
                         f"plant.physics_dt = {physics_dt:g} s")
    return k


@numba.njit(cache=True, nogil=True)
def _record(k, qpos, qvel, signals, ctrl, log, vmax):
    """Copies step k's state and signals into row k of the log and holds tau on the actuators.

    Returns False (and applies no torque) if the state or torque left its sane range: |qdot| <= vmax,
    everything finite. One call per step: the check costs nothing next to the dispatch.
    """
    ok = True
    for i in range(qpos.shape[0]):
        log[k, 0, i] = qpos[i]
        log[k, 1, i] = qvel[i]
        tau = signals[_TAU, i]
        if not (math.isfinite(tau) and math.isfinite(qvel[i]) and abs(qvel[i]) <= vmax):
            ok = False
    for r in range(signals.shape[0]):
        for i in range(signals.shape[1]):
            log[k, 2 + r, i] = signals[r, i]
    for i in range(qpos.shape[0]):
        ctrl[i] = signals[_TAU, i] if ok else 0.0
    return ok


@numba.njit(cache=True, nogil=True)
def _record_batch(k, qpos, qvel, signals, ctrl, logs, active, failed_at, vmax):
    """_record for every active run r (logs[r] is its log, vmax[r] its velocity guard).

    A run that fails its check at step k is deactivated (failed_at[r] = k), its velocity zeroed and
    its torque held at zero: a passive arm released from rest stays bounded, so it cannot disturb
    the shared simulator while the other runs go on.
    """
    for r in range(qpos.shape[0]):
        if active[r]:
            if not _record(k, qpos[r], qvel[r], signals[r], ctrl[r], logs[r], vmax[r]):
                active[r] = False
                failed_at[r] = k
                for i in range(qpos.shape[1]):
                    qvel[r, i] = 0.0


@numba.njit(cache=True, nogil=True)
def _measure_batch(k, qpos, noise, quantization, q_meas):
    """q_meas[r] = q[r] + noise[r, k], rounded to multiples of quantization[r] where that is > 0."""
    for r in range(qpos.shape[0]):
        qz = quantization[r]
        for i in range(qpos.shape[1]):
            y = qpos[r, i] + noise[r, k, i]
            q_meas[r, i] = np.rint(y / qz) * qz if qz > 0.0 else y


def simulate(plant: Plant, controller, *, q0: np.ndarray, qd0: np.ndarray, duration: float,
             control_dt: float, measure: Callable[[int, np.ndarray], np.ndarray] | None = None,
             max_abs_velocity: float = 1e3) -> Trajectory:
    """Runs the closed loop from (q0, qd0) for ``duration`` seconds.

    Args:
        plant: The true plant (its state is reset here).
        controller: ``__call__(t, q_meas) -> tau`` with a ``signals`` buffer (rows controller.SIGNALS;
            the loop logs it and applies its ``tau`` row); already ``reset``.
        q0: Initial joint angles, shape (n,), rad.
        qd0: Initial joint velocities, shape (n,), rad/s.
        duration: Horizon T, s.
        control_dt: Control period, s (a whole multiple of the physics step).
        measure: Optional ``(k, q_true) -> q_meas`` (noise, quantization); identity if None.
        max_abs_velocity: Divergence guard on |qdot|, rad/s.

    Returns:
        The trajectory, one row per control step at t_k = k h, k = 0..floor(T/h).

    Raises:
        SimulationDiverged: a state left its sane range (time and reason in the message).
    """
    n_sub = substeps(control_dt, plant.dt)
    n_steps = n_control_steps(duration, control_dt)
    n = plant.n_joints
    plant.reset(q0, qd0)
    log = np.empty((n_steps, 2 + controller.signals.shape[0], n))  # rows: q, qd, signals
    qm_log = None if measure is None else np.empty((n_steps, n))
    qpos, qvel, ctrl, signals = plant.qpos, plant.qvel, plant.ctrl, controller.signals
    advance = plant.advance
    vmax = float(max_abs_velocity)
    for k in range(n_steps):
        if measure is None:
            q_meas = qpos
        else:
            q_meas = measure(k, qpos)
            qm_log[k] = q_meas
        controller(k * control_dt, q_meas)
        if not _record(k, qpos, qvel, signals, ctrl, log, vmax):
            raise SimulationDiverged(divergence_reason(k, k * control_dt, log[k, 1], log[k, 2 + _TAU], vmax))
        advance(n_sub)
    return to_trajectory(np.arange(n_steps) * control_dt, log, qm_log)


def simulate_batch(plant: BatchPlant, controller: SlidingModeBatch, *, q0: np.ndarray, qd0: np.ndarray,
                   duration: float, control_dt: float, noise: np.ndarray | None = None,
                   quantization: np.ndarray | None = None,
                   max_abs_velocity: float | np.ndarray = 1e3) -> list[Trajectory | SimulationDiverged]:
    """Runs R closed loops in lockstep: per step one ``mj_step`` and one controller step for all.

    Each run evolves exactly as :func:`simulate` would evolve it alone (same arithmetic, independent
    trees in one model; tested bit for bit), and a run that diverges stops alone.

    Args:
        plant: The R true plants in one model.
        controller: The R controllers; already ``reset``.
        q0: Initial joint angles, shape (R, n), rad.
        qd0: Initial joint velocities, shape (R, n), rad/s.
        duration: Horizon T, s (common).
        control_dt: Control period, s (common).
        noise: Additive measurement noise per run and step, shape (R, n_steps, n), rad; None = none.
        quantization: Encoder resolution per run, shape (R,), rad (0 = none); used with ``noise``.
        max_abs_velocity: Divergence guard on |qdot|, rad/s: one value, or one per run (shape (R,)).

    Returns:
        Per run, its trajectory or the SimulationDiverged that stopped it.
    """
    R, n = plant.n_runs, plant.n_joints
    n_sub = substeps(control_dt, plant.dt)
    n_steps = n_control_steps(duration, control_dt)
    plant.reset(q0, qd0)
    logs = np.empty((R, n_steps, 2 + controller.signals.shape[1], n))
    qm_logs = None if noise is None else np.empty((R, n_steps, n))
    qz = np.zeros(R) if quantization is None else np.asarray(quantization, float)
    qpos, qvel, ctrl, signals = plant.qpos, plant.qvel, plant.ctrl, controller.signals
    active = controller.active
    failed_at = np.full(R, -1, dtype=np.int64)
    step, advance = controller.step, plant.advance
    vmax = np.broadcast_to(np.asarray(max_abs_velocity, float), (R,)).copy()
    for k in range(n_steps):
        if noise is None:
            q_meas = qpos
        else:
            q_meas = qm_logs[:, k]
            _measure_batch(k, qpos, noise, qz, q_meas)
        step(k * control_dt, q_meas)
        _record_batch(k, qpos, qvel, signals, ctrl, logs, active, failed_at, vmax)
        advance(n_sub)
    warned = plant.simulator_warnings()
    if warned:  # MuJoCo reset its data: no run of this batch can be trusted
        raise SimulationDiverged(f"MuJoCo reported {warned} in a batch of {R} runs")
    t = np.arange(n_steps) * control_dt
    out: list[Trajectory | SimulationDiverged] = []
    for r in range(R):
        k = int(failed_at[r])
        if k >= 0:
            out.append(SimulationDiverged(divergence_reason(k, t[k], logs[r, k, 1], logs[r, k, 2 + _TAU], vmax[r])))
            continue
        try:
            out.append(to_trajectory(t, logs[r], None if qm_logs is None else qm_logs[r]))
        except SimulationDiverged as exc:
            out.append(exc)
    return out


def n_control_steps(duration: float, control_dt: float) -> int:
    """Control steps of a run: t_k = k h for k = 0..floor(T/h)."""
    return int(np.floor(duration / control_dt + 1e-9)) + 1


def to_trajectory(t: np.ndarray, log: np.ndarray, qm_log: np.ndarray | None) -> Trajectory:
    """The trajectory over a loop's log (rows q, qd, then controller.SIGNALS); raises if anything is non-finite."""
    q_log, qd_log, sig_log = log[:, 0], log[:, 1], log[:, 2:]
    if not (np.isfinite(sig_log).all() and np.isfinite(q_log).all()):
        bad = int(np.argmax(~np.isfinite(sig_log).reshape(len(t), -1).all(axis=1)))
        raise SimulationDiverged(f"non-finite signal at t = {t[bad]:.4f} s")
    return Trajectory(t=t, q=q_log, qd=qd_log, q_meas=q_log.copy() if qm_log is None else qm_log,
                      theta_d=sig_log[:, 0], theta_d_dot=sig_log[:, 1], e1_hat=sig_log[:, 3], e2_hat=sig_log[:, 4],
                      sigma_hat=sig_log[:, 5], u=sig_log[:, 6], tau=sig_log[:, 7], sat_a=sig_log[:, 8] > 0.5,
                      sat_b=sig_log[:, 9] > 0.5)


def divergence_reason(k: int, t: float, qvel: np.ndarray, tau: np.ndarray, vmax: float) -> str:
    """Why step k failed the loop's check (|qdot| <= vmax, state and torque finite)."""
    if not (np.isfinite(qvel).all() and np.isfinite(tau).all()):
        return f"non-finite state or torque at t = {t:.4f} s (step {k})"
    peak = float(np.max(np.abs(qvel)))
    return (f"|qdot| = {peak:.3g} rad/s exceeds sim.max_abs_velocity = {vmax:g} "
            f"at t = {t:.4f} s (step {k})")
