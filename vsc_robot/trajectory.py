"""The result of a simulation: immutable arrays sampled at the control rate."""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Trajectory:
    """A closed-loop run, one row per control step (arrays are read-only).

    Attributes:
        t: Time, shape (T,), s.
        q: True joint angles, shape (T, n), rad.
        qd: True joint velocities, shape (T, n), rad/s (metrics/logging only).
        q_meas: Measured positions given to the controller, shape (T, n), rad.
        theta_d: Desired angles, shape (T, n), rad.
        theta_d_dot: Desired velocities, shape (T, n), rad/s.
        e1_hat: Estimated position error, shape (T, n), rad.
        e2_hat: Estimated velocity error, shape (T, n), rad/s.
        sigma_hat: Sliding variable on the estimates, shape (T, n), rad/s.
        u: Law output before H0, shape (T, n), rad/s^2.
        tau: Torque applied over the following period, shape (T, n), N m.
        sat_a: sat(m e2 + F01) active, shape (T, n), bool.
        sat_b: sat(rho + beta) active, shape (T, n), bool.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_meas: np.ndarray
    theta_d: np.ndarray
    theta_d_dot: np.ndarray
    e1_hat: np.ndarray
    e2_hat: np.ndarray
    sigma_hat: np.ndarray
    u: np.ndarray
    tau: np.ndarray
    sat_a: np.ndarray
    sat_b: np.ndarray

    def __post_init__(self):
        for f in fields(self):
            arr = np.ascontiguousarray(getattr(self, f.name))
            arr.setflags(write=False)
            object.__setattr__(self, f.name, arr)

    @property
    def n_joints(self) -> int:
        """Number of joints n."""
        return self.q.shape[1]

    @property
    def e1(self) -> np.ndarray:
        """True position error theta - theta_d, shape (T, n), rad."""
        return self.q - self.theta_d

    @property
    def e2(self) -> np.ndarray:
        """True velocity error, shape (T, n), rad/s."""
        return self.qd - self.theta_d_dot

    @property
    def qd_hat(self) -> np.ndarray:
        """Velocity estimate theta_d' + e2_hat, shape (T, n), rad/s."""
        return self.theta_d_dot + self.e2_hat

    def save(self, path: str | Path) -> None:
        """Writes all arrays to an ``.npz`` file (uncompressed: compression saves ~20% for 20x the time)."""
        np.savez(path, **{f.name: getattr(self, f.name) for f in fields(self)})

    @classmethod
    def load(cls, path: str | Path) -> "Trajectory":
        """Reads a file written by :meth:`save`."""
        with np.load(path) as z:
            return cls(**{f.name: z[f.name] for f in fields(cls)})
