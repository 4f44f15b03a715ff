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

import numpy as np

from vsc_robot.parts import Part, check_registry
from vsc_robot.registry import LAW_KINDS, load_modules

#: The kinds, in code order (vsc_robot.registry is the one list).
KINDS = LAW_KINDS
#: kind -> its module in this folder.
MODULES = load_modules(__name__, KINDS)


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


# The contracts the loop relies on, checked once at import (vsc_robot.parts.check_registry).
check_registry("law", MODULES)


# The compiled dispatch, derived from MODULES: numba overloads specialised on the kind code as a literal
# (vsc_robot.jit compiles the loop's kernels with the kinds as literals), so a run compiles only its own law.
# In Python (numba disabled, or a call from Python code) they look the module up.
# Measured per run-step in the batched loop (Panda, 32 runs; scripts/bench_batch.py): a call to a separately
# compiled kernel with a dozen array arguments costs ~0.1-0.4 us, mostly their reference counts. So the small
# evaluation_point (and each estimator's update, vsc_robot.estimators) is inlined into the loop's kernel
# (inline="always"); the law's command, whose inlining doubled the loop's compile time (7.7 -> 14.8 s), stays
# a call but is compiled without reference counting (``_nrt: False``: it only reads and writes the arrays it is
# given), which takes the call's cost from ~0.25 to ~0.08 us (two-link arm).
from numba.core import types as _nbtypes  # noqa: E402
from numba.core.errors import TypingError as _TypingError  # noqa: E402
from numba.extending import overload as _overload  # noqa: E402


def evaluation_point(kind, st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval):
    """The law of code ``kind``: where to evaluate the nominal model (writes q_eval, v_eval)."""
    MODULES[KINDS[kind]].evaluation_point(st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval)


def command(kind, k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model):
    """The law of code ``kind``: the torque and the estimators' model input."""
    MODULES[KINDS[kind]].command(k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau,
                                 d_model)



def _literal_module(kind, what: str):
    if not isinstance(kind, _nbtypes.IntegerLiteral):
        raise _TypingError(f"laws.{what}: the kind code must be a compile-time literal (compile the kernel with "
                           "vsc_robot.jit.compile_for)")
    return MODULES[KINDS[kind.literal_value]]


@_overload(evaluation_point, prefer_literal=True, inline="always")
def _evaluation_point(kind, st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval):
    fn = _literal_module(kind, "evaluation_point").evaluation_point

    def impl(kind, st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval):
        fn(st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval)
    return impl


@_overload(command, prefer_literal=True, jit_options={"_nrt": False})
def _command(kind, k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model):
    fn = _literal_module(kind, "command").command

    def impl(kind, k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model):
        fn(k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model)
    return impl
