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
    "estimator": {"update": ("k", "st", "mat", "q_meas", "qd_true", "theta_d", "theta_d_dot", "d_model", "e1_hat",
                             "e2_hat")},
    "law": {"evaluation_point": ("st", "mat", "theta_d", "theta_d_dot", "e1_hat", "e2_hat", "q_eval", "v_eval"),
            "command": ("k", "st", "mat", "theta_d", "theta_d_dot", "theta_d_ddot", "e1_hat", "e2_hat", "h0", "nle",
                        "g0", "tau", "d_model")},
}
#: Every estimator receives the plant's velocity ``qd_true`` as a named input (zeros unless it says
#: ``READS_TRUE_STATE``); only an estimator that says so may read it (checked on its kernel's source), and every
#: output of a run with one says so. One signature for every kind, no exception.
TRUE_STATE_INPUT = "qd_true"
#: Every law's ``command`` writes the estimators' model input into this output (checked on its source: the
#: kernel must use it, by writing its elements or handing it to a helper such as ``laws.common.model_input``).
MODEL_INPUT_OUTPUT = "d_model"


#: The properties each part family's modules must state (what the other modules ask of a kind; see
#: ``docs/extending.md`` for them and for the optional ones, whose defaults are stated there).
PROPERTIES = {
    "estimator": {"from_config": "from_config(config, s, nominal, path, rules): the parameters to run with",
                  "lag": "lag(s): the velocity estimate's low-frequency lag, s (the designs' loop delay)"},
    "law": {"from_config": "from_config(config, s, nominal, path, rules): the parameters to run with",
            "accel_authority": "accel_authority(s, params, rules): the error acceleration it can command, rad/s^2",
            "error_time_constant": "error_time_constant(s): its nominal error dynamics' slowest time constant, s",
            "SLIDING": "SLIDING: True for a sliding-mode law (the ultimate window waits for its reaching phase)"},
}


def _reads_name(fn, name: str, body_only: bool = False) -> bool:
    """The function's source loads the variable ``name`` (its body's statements only with ``body_only``: a
    parameter alone does not count either way). False when the source cannot be read."""
    import ast
    import inspect
    import textwrap

    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
    except (OSError, TypeError, SyntaxError):
        return False
    fdef = next((n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.Lambda))), None)
    body = fdef.body if isinstance(fdef, ast.FunctionDef) and body_only else [tree]
    return any(isinstance(n, ast.Name) and n.id == name and isinstance(n.ctx, ast.Load)
               for stmt in body for n in ast.walk(stmt))


class PartContractError(TypeError):
    """A part module breaks a contract the loop relies on (named at import, not found as a wrong result)."""


def check_registry(family: str, modules: dict) -> None:
    """Checks every module of a part family against the contracts the compiled loop relies on.

    Per module: a row declaration ``ROWS`` (:func:`vsc_robot.layout.rows`), logged ``SIGNALS`` that are
    consecutive rows of it in that order (the loop copies them as one block), ``prepare`` and ``reset``, the
    properties of :data:`PROPERTIES` (what other modules ask of the kind), the family's kernels with the
    parameters of :data:`KERNELS` (one signature for every kind, so the dispatch cannot pass an argument to
    the wrong parameter), a law's ``command`` that writes the model input :data:`MODEL_INPUT_OUTPUT`, and an
    estimator that reads :data:`TRUE_STATE_INPUT` only if it says ``READS_TRUE_STATE`` (both on the source).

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
        for name, what in PROPERTIES[family].items():
            value = getattr(mod, name, None)
            if value is None or (name.islower() and not callable(value)):
                raise PartContractError(f"{where}: no {name} (the part must state {what})")
        for name, params in KERNELS[family].items():
            kernel = getattr(mod, name, None)
            if kernel is None:
                raise PartContractError(f"{where}: no {name} kernel")
            py = getattr(kernel, "py_func", kernel)  # a numba dispatcher keeps the Python function
            got = tuple(inspect.signature(py).parameters)
            if got != params:
                raise PartContractError(f"{where}: {name}{got} must take {params}")
            if family == "law" and name == "command" and not _reads_name(py, MODEL_INPUT_OUTPUT, body_only=True):
                raise PartContractError(f"{where}: command never writes {MODEL_INPUT_OUTPUT} (every law computes the "
                                        "estimators' model input -theta_d'' + H0^-1 (tau - nle), or 0 without one)")
            if (family == "estimator" and not getattr(mod, "READS_TRUE_STATE", False)
                    and _reads_name(py, TRUE_STATE_INPUT)):
                raise PartContractError(f"{where}: {name} reads {TRUE_STATE_INPUT} (the plant's true velocity) but the "
                                        "module does not say READS_TRUE_STATE = True")


# --------------------------------------------------------------------------- a kind's own configuration

#: The scenario section of each family's kinds' tables: ``[estimator.<kind>]``, ``[controller.<law>]``.
SECTION = {"estimator": "estimator", "law": "controller"}


def param(default, *, unit: str = "", allowed: str = "", ok=None, per_joint: bool = False, whole: bool = False):
    """A field of a kind's configuration table, with the metadata validation, the tables and the docs read.

    Args:
        default: The value when the table leaves it out (a kind's rule reads 0 / ``()`` as "not given").
        unit: The field's unit, as the printed tables show it ("" = dimensionless).
        allowed: What the one-line error says a value must be, e.g. ``"> 0 rad/s^2 per joint (empty: the rule)"``.
        ok: A check of one value (of each value of a list); None = any value of the field's type.
        per_joint: A list of one value per joint (its length is checked against the model's joints).
        whole: ``ok`` checks the whole value (a list as one), not each of its values.
    """
    from dataclasses import field

    return field(default=default, metadata={"unit": unit, "allowed": allowed, "ok": ok, "per_joint": per_joint,
                                                 "whole": whole})


def config_type(module):
    """The type of a kind's scenario table: the module's ``Config`` (else its ``Params``, as in
    ``docs/extending.md``), or None when the kind has no table."""
    import dataclasses

    for name in ("Config", "Params"):
        tp = getattr(module, name, None)
        if dataclasses.is_dataclass(tp) and callable(getattr(module, "from_config", None)):
            return tp
    return None


def check_config(where: str, config) -> None:
    """Checks a kind's table against its fields' ``ok`` metadata (:func:`param`).

    Raises:
        vsc_robot.errors.ScenarioError: ``"<where>.<field>: must be <allowed> (got <value>)"``.
    """
    import dataclasses

    from vsc_robot.errors import ScenarioError

    for f in dataclasses.fields(config):
        ok = f.metadata.get("ok")
        value = getattr(config, f.name)
        values = (value,) if f.metadata.get("whole") or not isinstance(value, tuple) else value
        if ok is not None and not all(ok(x) for x in values):
            shown = list(value) if isinstance(value, tuple) else value
            raise ScenarioError(f"{where}.{f.name}: must be {f.metadata.get('allowed') or 'valid'} (got {shown!r})")


def own_table(s, module):
    """The scenario's table of ``module``'s kind (``[estimator.<kind>]`` / ``[controller.<law>]``): the file's,
    else the defaults of the module's configuration type (None when the kind has none)."""
    package, kind = module.__name__.rsplit(".", 1)
    spec = s.estimator if package.endswith("estimators") else s.controller
    tp = config_type(module)
    return spec.config_of(kind) or (tp() if tp is not None else None)
