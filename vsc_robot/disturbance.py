"""A disturbance on the true plant: a torque pulse in the middle of a run, never seen by the controller.

The block (Drake style: one named input, one named output, nothing else)::

    input   k              the control step about to be simulated (from the simulator's clock)
    output  qfrc_applied   the generalized force MuJoCo adds to the joints, N m, shape (n,) per run

    tau_dist(t_k) = torque   if start <= t_k < start + duration
                  = 0        otherwise

held over each control period (zero-order hold, like the controller's torque): the pulse covers the
control instants t_k = k h in [start, start + duration). It acts on the plant only, through MuJoCo's
``qfrc_applied`` (an external torque on the joints, beside the actuators: no effort limit, no lag,
and not in the logged ``tau``); the controller still receives q_meas alone, so it learns of the
pulse only through its effect on the joint angles, as a real controller would.

The scenario's ``[disturbance]`` section gives it (``torque``, ``start``, ``duration``); the plant
owns the block (:attr:`vsc_robot.plant.Plant.disturbance`) and its ``stepper`` threads it between
the physics steps, so the loop (:mod:`vsc_robot.simulate`) is unchanged. A payload change is not
built (it would change the shared MuJoCo model of a lockstep batch mid-run).
"""

from __future__ import annotations

import math

import numpy as np


class TorquePulse:
    """The pulse block of R runs stepped together (R = 1 for a single run).

    Args:
        torque: Pulse torque per run and joint, shape (R, n), N m (a zero row: that run is undisturbed).
        k_on: First control step of each run's pulse, shape (R,).
        k_off: First control step after it, shape (R,) (k_off <= k_on: no pulse).
    """

    def __init__(self, torque: np.ndarray, k_on: np.ndarray, k_off: np.ndarray):
        self.torque = np.asarray(torque, float)
        self.k_on = np.asarray(k_on, np.int64)
        self.k_off = np.asarray(k_off, np.int64)
        # The steps at which some run's output changes, and its new value: the only work of the block per step is
        # one dictionary look-up (a pulse is two events per run).
        self.events: dict[int, list[tuple[int, np.ndarray]]] = {}
        for r in range(self.torque.shape[0]):
            if self.k_off[r] > self.k_on[r] and np.any(self.torque[r]):
                self.events.setdefault(int(self.k_on[r]), []).append((r, self.torque[r].copy()))
                self.events.setdefault(int(self.k_off[r]), []).append((r, np.zeros_like(self.torque[r])))

    @classmethod
    def from_specs(cls, specs, n_joints: int, control_dt: float) -> TorquePulse | None:
        """The block of runs with these ``[disturbance]`` sections (:class:`vsc_robot.scenario.DisturbanceSpec`),
        or None if none of them is disturbed."""
        torque = np.zeros((len(specs), n_joints))
        k_on = np.zeros(len(specs), np.int64)
        k_off = np.zeros(len(specs), np.int64)
        for r, d in enumerate(specs):
            if not d.duration or not np.any(np.asarray(d.torque, float)):
                continue
            torque[r] = np.broadcast_to(np.asarray(d.torque, float), (n_joints,))
            k_on[r] = math.ceil(d.start / control_dt - 1e-9)              # first t_k >= start
            k_off[r] = math.ceil((d.start + d.duration) / control_dt - 1e-9)  # first t_k >= start + duration
        block = cls(torque, k_on, k_off)
        return block if block.events else None

    def wrap(self, advance, qfrc_applied: np.ndarray, data, control_dt: float):
        """The stepper with the pulse: before control step k's physics steps, the runs whose pulse starts or ends at
        k get their new ``qfrc_applied`` row (shape (R, n) view into MuJoCo's buffer; it holds between events).

        k is read from the simulator's clock (k = round(t / h)), so a reset (``mj_resetData``: t = 0 and
        ``qfrc_applied`` = 0) replays the pulse, as in an environment's new episode.
        """
        events = self.events

        def step() -> None:
            changes = events.get(int(data.time / control_dt + 0.5))
            if changes is not None:
                for r, value in changes:
                    qfrc_applied[r] = value
            advance()

        return step
