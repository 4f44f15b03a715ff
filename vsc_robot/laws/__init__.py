"""Control laws: parts that turn the estimate and the nominal model into a torque.

Each built-in law is a module with a typed ``Params`` dataclass, ``prepare`` / ``reset`` (Python)
and two compiled kernels: ``evaluation_point`` (where the nominal model is evaluated this step)
and ``command`` (the torque, clamped to the known actuator limits, and the estimators' model input
d = -theta_d'' + H0^-1 (tau - C0 v - g0)). :func:`evaluation_point` and :func:`command` dispatch on
the law's kind code inside compiled code.

===================  ====================================================================
kind                 law
===================  ====================================================================
``oh1994``           the thesis' globally bounded saturated sliding-mode law (Ch. 4)
``super_twisting``   second-order sliding mode (Levant) on the same surface, nominal compensation
``pd_gravity``       PD on the estimated errors + nominal gravity
``computed_torque``  H0 (theta_d'' - Kd e2_hat - Kp e1_hat) + C0 qd_hat + g0
``robust_torque``    Slotine & Li's robust law in torque space, boundary layer, bounded integral,
                     nominal friction on the desired velocity, projected estimates
===================  ====================================================================

Numba's cache is keyed on a digest of every source file (see :mod:`vsc_robot`): an edited law compiles afresh.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numba
import numpy as np

from vsc_robot.laws import computed_torque, oh1994, pd_gravity, robust_torque, super_twisting
from vsc_robot.parts import Part, check_registry

KINDS = ("oh1994", "super_twisting", "pd_gravity", "computed_torque", "robust_torque")
OH1994, SUPER_TWISTING, PD_GRAVITY, COMPUTED_TORQUE, ROBUST_TORQUE = range(len(KINDS))
MODULES = {"oh1994": oh1994, "super_twisting": super_twisting, "pd_gravity": pd_gravity,
           "computed_torque": computed_torque, "robust_torque": robust_torque}


@dataclass
class LawPart(Part):
    """A built law (see :class:`vsc_robot.parts.Part`)."""

    KINDS: ClassVar[tuple[str, ...]] = KINDS
    MODULES: ClassVar[dict] = MODULES

    def reset(self) -> None:
        """Clears the law's state."""
        self.module.reset(self.st, self.mat)


def make(kind: str, params, nominal, path, n: int, h: float, tau_max: np.ndarray) -> LawPart:
    """Builds a law of ``kind`` (see each module's ``prepare``)."""
    st, mat = MODULES[kind].prepare(params, nominal, path, n, h, tau_max)
    return LawPart(kind, params, st, mat)


@numba.njit(cache=True, nogil=True, inline="always")
def evaluation_point(kind, st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval):
    """The law of code ``kind``: where to evaluate the nominal model (writes q_eval, v_eval)."""
    if kind == OH1994:
        oh1994.evaluation_point(st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval)
    elif kind == SUPER_TWISTING:
        super_twisting.evaluation_point(st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval)
    elif kind == PD_GRAVITY:
        pd_gravity.evaluation_point(st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval)
    elif kind == COMPUTED_TORQUE:
        computed_torque.evaluation_point(st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval)
    elif kind == ROBUST_TORQUE:
        robust_torque.evaluation_point(st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval)


@numba.njit(cache=True, nogil=True, inline="always")
def command(kind, k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model):
    """The law of code ``kind``: the torque and the estimators' model input."""
    if kind == OH1994:
        oh1994.command(k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model)
    elif kind == SUPER_TWISTING:
        super_twisting.command(k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau,
                               d_model)
    elif kind == PD_GRAVITY:
        pd_gravity.command(k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model)
    elif kind == COMPUTED_TORQUE:
        computed_torque.command(k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau,
                                d_model)
    elif kind == ROBUST_TORQUE:
        robust_torque.command(k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau,
                              d_model)


# The contracts the loop relies on, checked once at import (vsc_robot.parts.check_registry).
check_registry("law", MODULES)


# Compile only the part a run uses: the dispatch specialised on a literal kind code (vsc_robot.simulate
# compiles the loop's kernels with the kinds as literals). Every kind's arithmetic is the same as in the
# elif chain above, so the results are too (bit for bit); a non-literal kind falls back to that chain.
from numba.core import types as _nbtypes  # noqa: E402
from numba.extending import overload as _overload  # noqa: E402


def evaluation_point_of(kind, st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval):
    """:func:`evaluation_point` compiling only the law of a literal ``kind`` code (in Python: the same)."""
    evaluation_point(kind, st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval)


def command_of(kind, k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model):
    """:func:`command` compiling only the law of a literal ``kind`` code (in Python: the same)."""
    command(kind, k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model)


@_overload(evaluation_point_of, prefer_literal=True)
def _evaluation_point_of(kind, st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval):
    if isinstance(kind, _nbtypes.IntegerLiteral):
        fn = MODULES[KINDS[kind.literal_value]].evaluation_point

        def impl(kind, st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval):
            fn(st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval)
        return impl

    def generic(kind, st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval):
        evaluation_point(kind, st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval)
    return generic


@_overload(command_of, prefer_literal=True)
def _command_of(kind, k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model):
    if isinstance(kind, _nbtypes.IntegerLiteral):
        fn = MODULES[KINDS[kind.literal_value]].command

        def impl(kind, k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model):
            fn(k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model)
        return impl

    def generic(kind, k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model):
        command(kind, k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model)
    return generic
