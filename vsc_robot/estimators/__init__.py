"""Velocity estimators: parts that turn measured positions into (e1_hat, e2_hat).

Each built-in estimator is a module with a typed ``Params`` dataclass, ``prepare`` / ``reset`` (Python)
and a compiled ``update`` kernel (see ``high_gain.py`` for the shape). :func:`update` dispatches on
the estimator's kind code inside compiled code, so a composition of any estimator with any law
costs the same two kernel calls per step.

=====================  ==========================================================  ===========
kind                   what                                                         reads plant
=====================  ==========================================================  ===========
``high_gain``          the thesis' observer (4.3)-(4.4), exact FOH/ZOH discretization  no
``finite_difference``  backward difference + first-order low-pass                   no
``levant``             Levant's robust exact differentiator, implicit discretization  no
``eso``                linear extended state observer (Gao), nominal model as input  no
``kalman``             steady-state Kalman filter, constant velocity + white accel.  no
``true_velocity``      the plant's velocity (the ideal sensor), NOT realizable           YES
``ehgo``               Khalil's extended high-gain observer (Freidovich & Khalil 2008)  no
=====================  ==========================================================  ===========

Numba's cache directory is keyed on a digest of every source file of the package (see :mod:`vsc_robot`),
so an edit to a part module compiles afresh; nothing needs deleting by hand.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numba
import numpy as np

from vsc_robot.estimators import ehgo, eso, finite_difference, high_gain, kalman, levant, true_velocity
from vsc_robot.parts import Part, check_registry

KINDS = ("high_gain", "finite_difference", "levant", "eso", "kalman", "true_velocity", "ehgo")
HIGH_GAIN, FINITE_DIFFERENCE, LEVANT, ESO, KALMAN, TRUE_VELOCITY, EHGO = range(len(KINDS))
MODULES = {"high_gain": high_gain, "finite_difference": finite_difference, "levant": levant, "eso": eso,
           "kalman": kalman, "true_velocity": true_velocity, "ehgo": ehgo}


@dataclass
class EstimatorPart(Part):
    """A built estimator (see :class:`vsc_robot.parts.Part`).

    Attributes:
        reads_true_state: True if the loop must hand it the plant's velocity (``true_velocity``).
    """

    KINDS: ClassVar[tuple[str, ...]] = KINDS
    MODULES: ClassVar[dict] = MODULES

    reads_true_state: bool = False

    def reset(self, e1_hat0: np.ndarray, e2_hat0: np.ndarray) -> None:
        """Sets the initial estimate (rad, rad/s, shape (n,) each)."""
        self.module.reset(self.st, self.mat, e1_hat0, e2_hat0)


def make(kind: str, params, n: int, h: float) -> EstimatorPart:
    """Builds an estimator of ``kind`` with ``params`` for n joints at control period h."""
    mod = MODULES[kind]
    st, mat = mod.prepare(params, n, h)
    return EstimatorPart(kind, params, st, mat, bool(getattr(mod, "READS_TRUE_STATE", False)))


@numba.njit(cache=True, nogil=True, inline="always")
def update(kind, k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
    """The estimator of code ``kind``: one sample (see each module's ``update``).

    ``qd_true`` (the plant's velocity) is handed on only to ``true_velocity``; the loop passes zeros
    to every other estimator.
    """
    if kind == HIGH_GAIN:
        high_gain.update(k, st, mat, q_meas, theta_d, theta_d_dot, d_model, e1_hat, e2_hat)
    elif kind == FINITE_DIFFERENCE:
        finite_difference.update(k, st, mat, q_meas, theta_d, theta_d_dot, d_model, e1_hat, e2_hat)
    elif kind == LEVANT:
        levant.update(k, st, mat, q_meas, theta_d, theta_d_dot, d_model, e1_hat, e2_hat)
    elif kind == ESO:
        eso.update(k, st, mat, q_meas, theta_d, theta_d_dot, d_model, e1_hat, e2_hat)
    elif kind == KALMAN:
        kalman.update(k, st, mat, q_meas, theta_d, theta_d_dot, d_model, e1_hat, e2_hat)
    elif kind == TRUE_VELOCITY:
        true_velocity.update(k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, e1_hat, e2_hat)
    elif kind == EHGO:
        ehgo.update(k, st, mat, q_meas, theta_d, theta_d_dot, d_model, e1_hat, e2_hat)


# The contracts the loop relies on, checked once at import (vsc_robot.parts.check_registry).
check_registry("estimator", MODULES)


# Compile only the part a run uses: the dispatch specialised on a literal kind code (vsc_robot.simulate
# compiles the loop's kernels with the kinds as literals). Every kind's arithmetic is the same as in the
# elif chain above, so the results are too (bit for bit); a non-literal kind falls back to that chain.
from numba.core import types as _nbtypes  # noqa: E402
from numba.extending import overload as _overload  # noqa: E402


def update_of(kind, k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
    """:func:`update` that compiles only the estimator of a literal ``kind`` code (in Python: :func:`update`)."""
    update(kind, k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat)


@_overload(update_of, prefer_literal=True)
def _update_of(kind, k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
    if isinstance(kind, _nbtypes.IntegerLiteral):
        mod = MODULES[KINDS[kind.literal_value]]
        fn = mod.update
        if getattr(mod, "READS_TRUE_STATE", False):
            def impl(kind, k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
                fn(k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, e1_hat, e2_hat)
        else:
            def impl(kind, k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
                fn(k, st, mat, q_meas, theta_d, theta_d_dot, d_model, e1_hat, e2_hat)
        return impl

    def generic(kind, k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
        update(kind, k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat)
    return generic
