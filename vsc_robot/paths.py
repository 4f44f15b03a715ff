"""Desired joint paths theta_d(t) and their derivatives: pure functions of time."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CosinePath:
    """theta_d(t) = q0 + A (1 - cos(omega t)) per joint (the thesis' path family).

    Attributes:
        q0: Start configuration, shape (n,), rad.
        amplitude: A, shape (n,), rad.
        omega: Angular frequency, rad/s.
    """

    q0: np.ndarray
    amplitude: np.ndarray
    omega: float

    @classmethod
    def from_degrees(cls, q0_deg, amplitude_deg, omega: float) -> "CosinePath":
        """Builds the path from degrees (scenario units)."""
        return cls(np.deg2rad(np.asarray(q0_deg, float)), np.deg2rad(np.asarray(amplitude_deg, float)),
                   float(omega))

    @property
    def n_joints(self) -> int:
        """Number of joints n."""
        return len(self.q0)

    def __call__(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """theta_d, theta_d', theta_d'' at time(s) t.

        Args:
            t: Scalar or array of shape (T,), s.

        Returns:
            Three arrays of shape (n,) or (T, n): rad, rad/s, rad/s^2.
        """
        t = np.asarray(t, float)[..., None]
        c, s = np.cos(self.omega * t), np.sin(self.omega * t)
        a, w = self.amplitude, self.omega
        return self.q0 + a * (1 - c), a * w * s, a * w * w * c

    def eval_into(self, t: float, out: np.ndarray) -> None:
        """Writes theta_d, theta_d', theta_d'' at scalar t into rows 0..2 of ``out`` (3, n).

        The hot-loop form: no allocation beyond numpy's scalar temporaries.
        """
        c = math.cos(self.omega * t)
        s = math.sin(self.omega * t)
        trig = self._trig
        trig[0, 0] = 1.0 - c
        trig[1, 0] = s
        trig[2, 0] = c
        np.multiply(self._coef, trig, out=out)
        out[0] += self.q0

    @property
    def _coef(self) -> np.ndarray:
        coef = self.__dict__.get("_coef_cache")
        if coef is None:
            a, w = self.amplitude, self.omega
            coef = np.stack([a, a * w, a * w * w])
            object.__setattr__(self, "_coef_cache", coef)
            object.__setattr__(self, "_trig_cache", np.zeros((3, 1)))
        return coef

    @property
    def _trig(self) -> np.ndarray:
        self._coef  # noqa: B018 - builds the caches
        return self.__dict__["_trig_cache"]

    def peak_speed(self) -> np.ndarray:
        """max_t |theta_d'(t)| per joint, rad/s."""
        return np.abs(self.amplitude) * self.omega
