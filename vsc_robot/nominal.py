"""The controller's nominal model: Pinocchio on the same MJCF, with the nominal payload.

The only module that imports ``pinocchio``. Like Pinocchio's own examples, a
constant ``Model`` and one ``Data`` workspace are built once and reused in the
hot loop.
"""

from __future__ import annotations

import functools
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

    @classmethod
    def from_pinocchio(cls, model: "pin.Model", gravity: float | None = None) -> "NominalModel":
        """A NominalModel around a copy of a Pinocchio model (gravity kept unless given)."""
        self = cls.__new__(cls)
        self.model = pin.Model(model)
        if gravity is not None:
            self.model.gravity.linear = np.array([0.0, 0.0, -float(gravity)])
        self.data = self.model.createData()
        self.n_joints = self.model.nv
        self._zero = np.zeros(self.n_joints)
        return self

    def without_armature(self) -> "NominalModel":
        """The same arm without rotor inertia (a copy)."""
        out = NominalModel.from_pinocchio(self.model)
        out.model.armature = np.zeros(self.n_joints)
        return out

    def only_link(self, j: int) -> "NominalModel":
        """A copy in which every body but the one joint ``j`` (0-based) moves is massless, without rotor
        inertia: joint j's share of the torque, the dynamics being linear in the inertial parameters."""
        out = self.without_armature()
        for k in range(1, out.model.njoints):
            if k != j + 1:
                out.model.inertias[k] = pin.Inertia.Zero()
        return out

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """RNEA: H(q) qdd + C(q, qd) qd + g(q), shape (n,), N m (rotor inertia included)."""
        return pin.rnea(self.model, self.data, q, qd, qdd).copy()

    def coriolis_matrix(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """C(q, qd), shape (n, n), N m s/rad (Pinocchio's: H' - 2C skew; linear in qd)."""
        return pin.computeCoriolisMatrix(self.model, self.data, q, qd).copy()

    def mass_diagonal(self, q: np.ndarray) -> np.ndarray:
        """diag H(q), shape (n,), kg m^2."""
        return np.diag(pin.crba(self.model, self.data, q)).copy()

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

        What the laws ask for per step, all at their evaluation point p:

        ===================  ======================================================================
        ``oh1994``           H0 (its Cholesky factor: F01, F02; tau = H0 w + g0), C0 v + g0, g0
        ``pd_gravity``       g0 (the torque); H0, C0 v + g0 (the estimators' model input)
        ``computed_torque``  H0, C0 v + g0 (the torque and the model input)
        ``robust_torque``    H0, C0 v + g0 (at q_p, qd_r; the torque and the model input)
        ``super_twisting``   H0, C0 v + g0
        ===================  ======================================================================

        Pinocchio's cheapest algorithms for them are ``crba`` + ``nonLinearEffects``
        + ``computeGeneralizedGravity``, but that is three Python calls: measured in the thesis run (one
        process, interleaved, 2 cores), the single run costs 7-13 % more per step with them than with one
        ``computeAllTerms`` (which also computes Jacobians and energies, in C++), and their H0 and g0
        differ from computeAllTerms' in the last bits, which would move every stored result. A batch uses
        the same call (its results must be the single run's bit for bit), once per group of arms.

        Returns:
            ``(update, h0, nle, g0)``: calling ``update(q, qd)`` (``computeAllTerms``) refreshes the
            three arrays, which are views into a Data workspace of their own (so the other methods
            cannot overwrite them): h0 shape (n, n) (upper triangle valid), nle and g0 shape (n,).
        """
        model, data = self.model, self.model.createData()
        update = functools.partial(pin.computeAllTerms, model, data)  # no Python frame per call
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


def forest_all_terms_views(nominals: list[NominalModel]):
    """The hot-loop form of R nominal models at once: one Pinocchio pass over a forest of R trees.

    Pinocchio has no batched API, but a model whose universe carries R independent arms is one:
    its joint-space quantities are block-diagonal, block r being arm r's (bit for bit, tested).
    One ``computeAllTerms`` call then costs the Python dispatch once instead of R times.

    Args:
        nominals: R nominal models with the same number of joints n, all under the same gravity.

    Returns:
        ``(update, h0, nle, g0)``: ``update(q, qd)`` with q, qd of shape (R n,) (run r's block is
        [r n, (r + 1) n)) refreshes h0 shape (R n, R n) (upper triangle of each diagonal block
        valid), nle and g0 shape (R n,).
    """
    forest = pin.Model()
    firsts = []
    for r, nom in enumerate(nominals):
        firsts.append(forest.njoints)
        tree = pin.Model(nom.model)
        for j in range(1, tree.njoints):  # unique names: appendModel refuses duplicates
            tree.names[j] = f"r{r}/{tree.names[j]}"
        for frame in tree.frames:
            if frame.name != "universe":
                frame.name = f"r{r}/{frame.name}"
        forest = pin.appendModel(forest, tree, 0, pin.SE3.Identity())
    # appendModel recombines the bodies' inertias of every tree it copies (not bit for bit: it differs
    # in the last digits with a massless payload), so each arm's joint inertias and placements are
    # copied back once the forest is complete.
    for nom, first in zip(nominals, firsts):
        for j in range(1, nom.model.njoints):
            forest.inertias[first + j - 1] = nom.model.inertias[j]
            forest.jointPlacements[first + j - 1] = nom.model.jointPlacements[j]
    # appendModel does not carry the rotor inertias (model.armature) over either.
    forest.armature = np.concatenate([np.asarray(n.model.armature, float) for n in nominals])
    forest.gravity = nominals[0].model.gravity
    if any(not np.array_equal(n.model.gravity.linear, forest.gravity.linear) for n in nominals):
        raise ValueError("forest_all_terms_views: the nominal models differ in gravity")
    data = forest.createData()
    update = functools.partial(pin.computeAllTerms, forest, data)
    update(np.zeros(forest.nq), np.zeros(forest.nv))
    return update, data.M, data.nle, data.g
