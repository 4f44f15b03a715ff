"""Velocity estimators: parts that turn measured positions into (e1_hat, e2_hat).

Each built-in estimator is a module with a typed ``Params`` dataclass, its scenario table ``Config`` and
``from_config`` (its tuning rule), the properties others ask of it (``lag``, ...; ``docs/extending.md``),
``prepare`` / ``reset`` (Python) and a compiled ``update`` kernel (see ``high_gain.py`` for the shape). :func:`update` dispatches on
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

import numpy as np

from vsc_robot.parts import Part, check_registry
from vsc_robot.registry import ESTIMATOR_KINDS, load_modules

#: The kinds, in code order (vsc_robot.registry is the one list).
KINDS = ESTIMATOR_KINDS
#: kind -> its module in this folder.
MODULES = load_modules(__name__, KINDS)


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


# The contracts the loop relies on, checked once at import (vsc_robot.parts.check_registry).
check_registry("estimator", MODULES)


# The compiled dispatch, derived from MODULES: a numba overload specialised on the kind code as a literal
# (vsc_robot.jit compiles the loop's kernels with the kinds as literals), so a run compiles only its own
# estimator. In Python (numba disabled, or a call from Python code) it looks the module up.
from numba.core import types as _nbtypes  # noqa: E402
from numba.core.errors import TypingError as _TypingError  # noqa: E402
from numba.extending import overload as _overload  # noqa: E402


def update(kind, k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
    """The estimator of code ``kind``: one sample (see each module's ``update``; one signature for every kind).

    ``qd_true`` (the plant's velocity) is every estimator's input; only the one that says ``READS_TRUE_STATE``
    (``true_velocity``) reads it, and the loop passes zeros to every other one. Compiled code must call it with
    ``kind`` a literal (:func:`vsc_robot.jit.compile_for`).
    """
    MODULES[KINDS[kind]].update(k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat)


@_overload(update, prefer_literal=True, inline="always")
def _update(kind, k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
    if not isinstance(kind, _nbtypes.IntegerLiteral):
        raise _TypingError("estimators.update: the kind code must be a compile-time literal (compile the kernel "
                           "with vsc_robot.jit.compile_for)")
    fn = MODULES[KINDS[kind.literal_value]].update

    def impl(kind, k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
        fn(k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat)
    return impl
