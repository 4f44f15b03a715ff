"""The controller's nominal model: Pinocchio on the same MJCF, with the nominal payload.

The only module that imports ``pinocchio``. Like Pinocchio's own examples, a
constant ``Model`` and one ``Data`` workspace are built once and reused in the
hot loop.
"""

from __future__ import annotations

import functools
import os
import tempfile
from dataclasses import dataclass

import numba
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

    def term_views(self) -> "TermViews":
        """The hot-loop form: this arm's nominal terms, refreshed in place (see :class:`TermViews`)."""
        return _term_views(self.model, one_call=self.n_joints <= ONE_CALL_MAX_JOINTS)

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


@numba.njit(cache=True, nogil=True, inline="always")
def gravity_torque(ag_t, gravity, g0):
    """g0 = -A_lin^T g: the generalized gravity from the momentum matrix (``computeAllTerms``' formula).

    ``crba`` in the world convention leaves A = [A_lin; A_ang] = oYcrb J in Pinocchio's Data (the world-frame
    momentum matrix, linear rows first); -A_lin^T g is the gradient of the potential energy. The sum runs in
    the order Eigen's product runs it (signs included), so g0 is ``computeAllTerms``' g bit for bit (tested).

    Args:
        ag_t: A transposed, shape (m, 6) (row i: joint i's column of A; columns 0-2 its linear part), kg m/s.
        gravity: The gravity vector, shape (3,), m/s^2.
        g0: Out: the generalized gravity, shape (m,), N m.
    """
    for i in range(g0.shape[0]):
        g0[i] = ((-ag_t[i, 0]) * gravity[0] + (-ag_t[i, 1]) * gravity[1]) + (-ag_t[i, 2]) * gravity[2]


@dataclass(frozen=True)
class TermViews:
    """The nominal terms of one Pinocchio model (an arm, or a forest of arms) in place, for the hot loop.

    What the laws ask for per step, all at their evaluation point p = (q, v):

    ===================  ======================================================================
    ``oh1994``           H0 (its Cholesky factor: F01, F02; tau = H0 w + g0), C0 v + g0, g0
    ``pd_gravity``       g0 (the torque); H0, C0 v + g0 (the estimators' model input)
    ``computed_torque``  H0, C0 v + g0 (the torque and the model input)
    ``robust_torque``    H0, C0 v + g0 (at q_p, qd_r; the torque and the model input)
    ``super_twisting``   H0, C0 v + g0
    ===================  ======================================================================

    Per step the loop writes p into :attr:`q` and :attr:`v` and calls each of :attr:`calls` in order:
    Pinocchio's ``crba`` in the world convention (H0, and the momentum matrix A it builds on the way) and
    ``rnea`` with zero acceleration (C0 v + g0), or for a small arm alone one ``computeAllTerms`` (the same
    values and A, in one call: :data:`ONE_CALL_MAX_JOINTS`); its compiled kernel then takes g0 from A
    (:func:`gravity_torque`). These are the cheapest of Pinocchio's algorithms for the three terms, measured
    (``scripts/bench_floor.py``), and they give ``computeAllTerms``' values bit for bit (which the stored
    results were computed with; tested): ``crba``'s default local convention and ``nonLinearEffects`` /
    ``computeGeneralizedGravity`` differ from it in the last bits. Nothing is allocated per step but the
    bindings' return values.

    Attributes:
        calls: Zero-argument callables (Pinocchio's C++ through its bindings, no Python frame), in order.
        q: The evaluation configuration, shape (m,), rad (the loop writes it).
        v: The evaluation velocity, shape (m,), rad/s (the loop writes it).
        h0: H0(q), shape (m, m), column-major (Data's own memory), kg m^2; upper triangle valid.
        nle: C0(q, v) v + g0(q), shape (m,), N m (Data's own memory).
        ag_t: The momentum matrix A transposed, shape (m, 6) (Data's own memory), for :func:`gravity_torque`.
        gravity: The model's gravity vector, shape (3,), m/s^2.
        g0: g0(q), shape (m,), N m: written by :func:`gravity_torque`, not by ``calls``.
    """

    calls: tuple
    q: np.ndarray
    v: np.ndarray
    h0: np.ndarray
    nle: np.ndarray
    ag_t: np.ndarray
    gravity: np.ndarray
    g0: np.ndarray

    def refresh(self, q: np.ndarray, v: np.ndarray) -> None:
        """Runs Pinocchio's calls at (q, v): h0, nle and ag_t, not g0 (the loop's kernel takes it from ag_t)."""
        self.q[:] = q
        self.v[:] = v
        for call in self.calls:
            call()

    def update(self, q: np.ndarray, v: np.ndarray) -> None:
        """Refreshes every term at (q, v) from Python, g0 included."""
        self.refresh(q, v)
        gravity_torque(self.ag_t, self.gravity, self.g0)


#: Arms of at most this many joints (alone, not in a forest) get their terms from one ``computeAllTerms``
#: call instead of crba + rnea: the same values bit for bit (it computes H0 and C0 v + g0 by the same
#: formulas and leaves the same momentum matrix; tested), and for a small arm one call's binding cost
#: outweighs the terms it computes in vain (us per step, one arm, quiet: two-link 1.12 against 1.23; UR5 2.77
#: against 2.20, Panda 3.26 against 2.47).
ONE_CALL_MAX_JOINTS = 3


def _term_views(model: "pin.Model", one_call: bool = False) -> TermViews:
    data = model.createData()
    m = model.nv
    q, v, zero_acc = np.zeros(model.nq), np.zeros(m), np.zeros(m)
    if one_call:
        calls = (functools.partial(pin.computeAllTerms, model, data, q, v),)
    else:
        calls = (functools.partial(pin.crba, model, data, q, pin.Convention.WORLD),
                 functools.partial(pin.rnea, model, data, q, v, zero_acc))
    for call in calls:  # fills the outputs once (Data holds them from its creation: no reallocation later)
        call()
    h0, nle, ag_t = data.M, (data.nle if one_call else data.tau), data.Ag.T
    if not (h0.flags.f_contiguous and nle.flags.c_contiguous and ag_t.flags.c_contiguous and ag_t.shape == (m, 6)):
        raise RuntimeError("nominal terms: Pinocchio's Data arrays are not laid out as the loop reads them")
    views = TermViews(calls=calls, q=q, v=v, h0=h0, nle=nle, ag_t=ag_t,
                      gravity=np.array(model.gravity.linear, dtype=float), g0=np.zeros(m))
    views.update(q, v)
    return views


def forest_term_views(nominals: list[NominalModel]) -> TermViews:
    """The hot-loop form of R nominal models at once: one Pinocchio pass over a forest of R trees.

    Pinocchio has no batched API, but a model whose universe carries R independent arms is one:
    its joint-space quantities are block-diagonal, block r being arm r's (bit for bit, tested).
    One call of each of Pinocchio's algorithms then costs the Python dispatch once instead of R times.

    Args:
        nominals: R nominal models with the same number of joints n, all under the same gravity.

    Returns:
        The forest's :class:`TermViews` (m = R n): run r's block is [r n, (r + 1) n) of q, v, nle, g0 and
        of ag_t's rows, and the diagonal block [r n, (r + 1) n)^2 of h0 (its upper triangle valid).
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
        raise ValueError("forest_term_views: the nominal models differ in gravity")
    return _term_views(forest)
