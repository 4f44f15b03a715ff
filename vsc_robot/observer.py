"""The high-gain observer (4.3)-(4.4), discretized exactly for its linear part.

Per joint i, in error coordinates (e1 = y - theta_d known from the measurement):

    e1_hat' = e2_hat + (alpha1/eps) (e1 - e1_hat)
    e2_hat' = d + (alpha2/eps^2) (e1 - e1_hat),   d = -theta_d'' + F0_i(e_hat) + [G0(e1_hat) tau]_i

Over one control period h the measurement e1 is interpolated linearly between
samples (first-order hold) and d is held (zero-order hold, as tau is). The
linear part is then integrated exactly with a matrix exponential, so the
discrete observer has the continuous one's poles exp(-h lambda / eps): stable
and accurate for any h/eps (tested up to 0.2), unlike forward Euler.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm


@dataclass(frozen=True)
class ObserverGains:
    """Per-joint discrete observer coefficients (same for every joint).

    ``x+ = Phi x + g_e * e1_k + g_d * d_k + g_r * (e1_{k+1} - e1_k)`` with x = (e1_hat, e2_hat).

    Attributes:
        phi: State transition, shape (2, 2).
        g_e: Response to a held e1, shape (2,).
        g_d: Response to a held d, shape (2,).
        g_r: Response to the ramp in e1 across the period, shape (2,).
    """

    phi: np.ndarray
    g_e: np.ndarray
    g_d: np.ndarray
    g_r: np.ndarray


def discretize(eps: float, alpha1: float, alpha2: float, h: float) -> ObserverGains:
    """Exact FOH/ZOH discretization of the per-joint observer.

    Args:
        eps: Observer parameter epsilon, s.
        alpha1: Gain alpha1.
        alpha2: Gain alpha2.
        h: Control period, s.

    Returns:
        The coefficients.
    """
    a = np.array([[-alpha1 / eps, 1.0], [-alpha2 / eps ** 2, 0.0]])
    b = np.array([[alpha1 / eps, 0.0], [alpha2 / eps ** 2, 1.0]])  # columns: e1, d
    # Augmented state [x, u, w]: x' = A x + B u, u' = w / h, w' = 0.
    z = np.zeros((6, 6))
    z[:2, :2] = a * h
    z[:2, 2:4] = b * h
    z[2:4, 4:6] = np.eye(2)
    ez = expm(z)
    phi, gam0, gam1 = ez[:2, :2], ez[:2, 2:4], ez[:2, 4:6]
    return ObserverGains(phi=phi, g_e=gam0[:, 0].copy(), g_d=gam0[:, 1].copy(), g_r=gam1[:, 0].copy())


def stacked_update_matrix(g: ObserverGains, n: int) -> np.ndarray:
    """Update as one matrix over all joints.

    Returns K of shape (2n, 5n) with ``[e1_hat; e2_hat]+ = K @ [e1_hat; e2_hat; e1_k; d_k; e1_{k+1}]``
    (each block a length-n vector).
    """
    eye = np.eye(n)
    cols = [g.phi[:, 0], g.phi[:, 1], g.g_e - g.g_r, g.g_d, g.g_r]
    return np.block([[c[r] * eye for c in cols] for r in range(2)])


class HighGainObserver:
    """Standalone observer (used by tests and by controllers that own one).

    Args:
        eps: Observer parameter epsilon, s.
        alpha1: Gain alpha1.
        alpha2: Gain alpha2.
        h: Sample period, s.
        n: Number of channels (joints).
    """

    def __init__(self, eps: float, alpha1: float, alpha2: float, h: float, n: int):
        self.gains = discretize(eps, alpha1, alpha2, h)
        self._k = stacked_update_matrix(self.gains, n)
        self._z = np.zeros((5, n))
        self._out = np.zeros(2 * n)
        self.n = n
        self._started = False

    def reset(self, e1_hat0: np.ndarray, e2_hat0: np.ndarray) -> None:
        """Sets the estimate (rad, rad/s) at the first sample."""
        self._z[:] = 0.0
        self._z[0] = e1_hat0
        self._z[1] = e2_hat0
        self._started = False

    def update(self, e1: np.ndarray, d_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advances to the new sample ``e1`` (rad), with ``d_prev`` (rad/s^2) held over the period.

        The first call only records the sample and returns the initial estimate.

        Returns:
            Views (e1_hat, e2_hat), shape (n,) each; valid until the next call.
        """
        z = self._z
        if self._started:
            z[3] = d_prev
            z[4] = e1
            np.dot(self._k, z.reshape(-1), out=self._out)
            z[0:2] = self._out.reshape(2, self.n)
        self._started = True
        z[2] = e1
        return z[0], z[1]
