"""What the compiled parts (estimators, laws) share on the Python side: a built part and its registry."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np


@dataclass
class Part:
    """A built part: its kind, typed parameters and per-run arrays (subclasses name their registry).

    Attributes:
        kind: One of the registry's kinds.
        params: The kind module's ``Params`` instance.
        st: Named-row state and parameters, shape (len(module.ROWS), n).
        mat: Matrices and scratch, 2-D.
    """

    KINDS: ClassVar[tuple[str, ...]] = ()
    MODULES: ClassVar[dict] = {}

    kind: str
    params: object
    st: np.ndarray
    mat: np.ndarray

    @property
    def code(self) -> int:
        """The kind's index in the registry (what the compiled dispatch reads)."""
        return self.KINDS.index(self.kind)

    @property
    def module(self):
        """The kind's module."""
        return self.MODULES[self.kind]

    @property
    def signals(self) -> tuple[str, ...]:
        """Rows of ``st`` logged per step."""
        return self.module.SIGNALS


#: The kernels each part family's modules must define, with their parameters in this order (the compiled
#: dispatch in the family's ``__init__`` calls every kind with the same arguments).
KERNELS = {
    "estimator": {"update": ("k", "st", "mat", "q_meas", "theta_d", "theta_d_dot", "d_model", "e1_hat", "e2_hat")},
    "law": {"evaluation_point": ("st", "mat", "theta_d", "theta_d_dot", "e1_hat", "e2_hat", "q_eval", "v_eval"),
            "command": ("k", "st", "mat", "theta_d", "theta_d_dot", "theta_d_ddot", "e1_hat", "e2_hat", "h0", "nle",
                        "g0", "tau", "d_model")},
}
#: The one documented exception: an estimator that reads the plant's velocity gets it as ``qd_true`` after
#: ``q_meas`` (and no model input); only ``true_velocity`` is such a part (it says so in every output).
TRUE_STATE_UPDATE = ("k", "st", "mat", "q_meas", "qd_true", "theta_d", "theta_d_dot", "e1_hat", "e2_hat")


class PartContractError(TypeError):
    """A part module breaks a contract the loop relies on (named at import, not found as a wrong result)."""


def check_registry(family: str, modules: dict) -> None:
    """Checks every module of a part family against the contracts the compiled loop relies on.

    Per module: a row declaration ``ROWS`` (:func:`vsc_robot.layout.rows`), logged ``SIGNALS`` that are
    consecutive rows of it in that order (the loop copies them as one block), ``prepare`` and ``reset``, and
    the family's kernels with the parameters of :data:`KERNELS` (one signature for every kind, so the dispatch
    cannot pass an argument to the wrong parameter).

    Args:
        family: ``"estimator"`` or ``"law"``.
        modules: The registry, kind -> module.

    Raises:
        PartContractError: naming the kind and the broken contract.
    """
    import inspect

    from vsc_robot.layout import span

    for kind, mod in modules.items():
        where = f"{family} {kind!r} ({mod.__name__})"
        rows_decl = getattr(mod, "ROWS", None)
        if rows_decl is None or not hasattr(rows_decl, "_fields"):
            raise PartContractError(f"{where}: no ROWS row declaration (vsc_robot.layout.rows)")
        signals = tuple(getattr(mod, "SIGNALS", ()))
        unknown = [s for s in signals if s not in rows_decl._fields]
        if unknown:
            raise PartContractError(f"{where}: SIGNALS {unknown} are not rows of ROWS")
        try:
            span(rows_decl, signals)
        except ValueError:
            raise PartContractError(f"{where}: SIGNALS {signals} must be consecutive rows of ROWS, in that order "
                                    "(the loop logs them as one block)") from None
        for fn in ("prepare", "reset"):
            if not callable(getattr(mod, fn, None)):
                raise PartContractError(f"{where}: no {fn}() function")
        for name, params in KERNELS[family].items():
            kernel = getattr(mod, name, None)
            if kernel is None:
                raise PartContractError(f"{where}: no {name} kernel")
            py = getattr(kernel, "py_func", kernel)  # a numba dispatcher keeps the Python function
            got = tuple(inspect.signature(py).parameters)
            expected = TRUE_STATE_UPDATE if getattr(mod, "READS_TRUE_STATE", False) and name == "update" else params
            if got != expected:
                raise PartContractError(f"{where}: {name}{got} must take {expected}")
