"""The controller's nominal model: Pinocchio on the same MJCF, with the nominal payload.

The only module that imports ``pinocchio``. Like Pinocchio's own examples, a
constant ``Model`` and one ``Data`` workspace are built once and reused in the
hot loop.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np
import pinocchio as pin


class NominalModel:
    """H0(q), C0(q, qd) qd, g0(q) of an arm.

    Args:
        xml: MJCF text (from :func:`vsc_robot.models.compose`) with the nominal payload.
        gravity: Gravity magnitude, m/s^2, along -z (set explicitly, not parsed).
    """

    def __init__(self, xml: str, gravity: float = 9.81):
        fd, path = tempfile.mkstemp(suffix=".xml")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(xml)
            self.model = pin.buildModelFromMJCF(path)
        finally:
            os.unlink(path)
        self.model.gravity.linear = np.array([0.0, 0.0, -float(gravity)])
        self.data = self.model.createData()
        self.n_joints = self.model.nv
        self._zero = np.zeros(self.n_joints)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """H0(q), shape (n, n), kg m^2 (symmetric)."""
        m = pin.crba(self.model, self.data, q).copy()
        return np.triu(m) + np.triu(m, 1).T

    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """C0(q, qd) qd + g0(q), shape (n,), N m."""
        return pin.nonLinearEffects(self.model, self.data, q, qd).copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g0(q), shape (n,), N m."""
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def forward_dynamics(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """H0^-1 (tau - C0 qd - g0), shape (n,), rad/s^2 (one ABA pass)."""
        return pin.aba(self.model, self.data, q, qd, tau)

    def drift(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """F0 = H0^-1 (-C0 qd - g0), shape (n,), rad/s^2."""
        return pin.aba(self.model, self.data, q, qd, self._zero)

    def all_terms_views(self):
        """The hot-loop form: one Pinocchio pass filling H0, C0 qd + g0 and g0 in place.

        Returns:
            ``(update, h0, nle, g0)``: calling ``update(q, qd)`` (``computeAllTerms``) refreshes the
            three arrays, which are views into a Data workspace of their own (so the other methods
            cannot overwrite them): h0 shape (n, n) (upper triangle valid), nle and g0 shape (n,).
        """
        model, data = self.model, self.model.createData()
        compute = pin.computeAllTerms

        def update(q, qd):
            compute(model, data, q, qd)

        update(np.zeros(self.n_joints), np.zeros(self.n_joints))  # allocates the outputs once
        return update, data.M, data.nle, data.g

    def joint_limits(self) -> np.ndarray:
        """Joint ranges recorded in the model, shape (n, 2), rad (+-inf where none).

        Information only: the plant does not enforce them (see vsc_robot.arms).
        """
        lo = np.array(self.model.lowerPositionLimit, dtype=float)
        hi = np.array(self.model.upperPositionLimit, dtype=float)
        big = np.abs(np.stack([lo, hi], axis=1)) > 1e10
        out = np.stack([lo, hi], axis=1)
        out[big[:, 0], 0] = -np.inf
        out[big[:, 1], 1] = np.inf
        return out
