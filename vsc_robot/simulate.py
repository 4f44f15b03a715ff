"""The closed loop: physics step, control period, zero-order hold. Returns a Trajectory.

Like dm_control's ``Environment.step``, the loop only orchestrates: it reads
the plant's positions, hands them (with time) to the controller, holds the
returned torque over ``n_substeps`` physics steps, and copies signals into
preallocated arrays. Nothing logged feeds back into the simulation.
"""

from __future__ import annotations

from typing import Callable

import numba
import numpy as np

from vsc_robot.errors import SimulationDiverged
from vsc_robot.plant import Plant
from vsc_robot.trajectory import Trajectory

_CHECK_EVERY = 256  # divergence check period, control steps


def substeps(control_dt: float, physics_dt: float) -> int:
    """Physics steps per control period; raises unless control_dt is a whole multiple."""
    ratio = control_dt / physics_dt
    k = int(round(ratio))
    if k < 1 or abs(ratio - k) > 1e-9 * max(1.0, ratio):
        raise ValueError(f"controller.control_dt = {control_dt:g} s must be a whole multiple of "
                         f"plant.physics_dt = {physics_dt:g} s")
    return k


@numba.njit(cache=True, nogil=True)
def _record(k, qpos, qvel, signals, tau, ctrl, log):
    """Copies step k's state and signals into row k of the log and holds tau on the actuators (one call)."""
    for i in range(qpos.shape[0]):
        log[k, 0, i] = qpos[i]
        log[k, 1, i] = qvel[i]
        ctrl[i] = tau[i]
    for r in range(signals.shape[0]):
        for i in range(signals.shape[1]):
            log[k, 2 + r, i] = signals[r, i]


def simulate(plant: Plant, controller, *, q0: np.ndarray, qd0: np.ndarray, duration: float,
             control_dt: float, measure: Callable[[int, np.ndarray], np.ndarray] | None = None,
             max_abs_velocity: float = 1e3) -> Trajectory:
    """Runs the closed loop from (q0, qd0) for ``duration`` seconds.

    Args:
        plant: The true plant (its state is reset here).
        controller: ``__call__(t, q_meas) -> tau`` with a ``signals`` buffer (see controller.SIGNALS);
            already ``reset``.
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
    n_steps = int(np.floor(duration / control_dt + 1e-9)) + 1
    n = plant.n_joints
    plant.reset(q0, qd0)
    t = np.arange(n_steps) * control_dt
    log = np.empty((n_steps, 2 + controller.signals.shape[0], n))  # rows: q, qd, signals
    q_log, qd_log, sig_log = log[:, 0], log[:, 1], log[:, 2:]
    qm_log = q_log if measure is None else np.empty((n_steps, n))
    qpos, qvel, ctrl, signals = plant.qpos, plant.qvel, plant.ctrl, controller.signals
    advance = plant.advance
    for k in range(n_steps):
        if measure is None:
            q_meas = qpos
        else:
            q_meas = measure(k, qpos)
            qm_log[k] = q_meas
        tau = controller(k * control_dt, q_meas)
        _record(k, qpos, qvel, signals, tau, ctrl, log)
        advance(n_sub)
        if k % _CHECK_EVERY == 0:
            _check(k, k * control_dt, qvel, tau, max_abs_velocity)
    _check(n_steps - 1, t[-1], qd_log[-1], sig_log[-1, 7], max_abs_velocity)
    if not (np.isfinite(sig_log).all() and np.isfinite(q_log).all()):
        bad = int(np.argmax(~np.isfinite(sig_log).reshape(n_steps, -1).all(axis=1)))
        raise SimulationDiverged(f"non-finite signal at t = {t[bad]:.4f} s")
    return Trajectory(t=t, q=q_log, qd=qd_log, q_meas=qm_log.copy() if measure is None else qm_log, theta_d=sig_log[:, 0], theta_d_dot=sig_log[:, 1],
                      e1_hat=sig_log[:, 3], e2_hat=sig_log[:, 4], sigma_hat=sig_log[:, 5], u=sig_log[:, 6],
                      tau=sig_log[:, 7], sat_a=sig_log[:, 8] > 0.5, sat_b=sig_log[:, 9] > 0.5)


def _check(k: int, t: float, qvel: np.ndarray, tau: np.ndarray, vmax: float) -> None:
    if not (np.isfinite(qvel).all() and np.isfinite(tau).all()):
        raise SimulationDiverged(f"non-finite state or torque at t = {t:.4f} s (step {k})")
    peak = float(np.max(np.abs(qvel)))
    if peak > vmax:
        raise SimulationDiverged(f"|qdot| = {peak:.3g} rad/s exceeds sim.max_abs_velocity = {vmax:g} "
                                 f"at t = {t:.4f} s (step {k})")
