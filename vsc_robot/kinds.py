"""Where the other modules ask about a part kind: its module, by family, from the registry.

A module outside ``estimators/``, ``laws/`` and ``paths/`` never branches on a kind's name (tested in
``tests/test_architecture.py``); it asks the kind's module for the property it needs: an estimator's ``lag``,
``peaking_time``, ``READS_TRUE_STATE``, ``tuned_fields``, ``at_bandwidth``; a law's ``accel_authority``,
``error_time_constant``, ``SLIDING``, ``HAS_DESIGN``, ``design_source``, ``tuned_fields`` (see
``docs/extending.md`` for the full list and the defaults of the optional ones).
"""

from __future__ import annotations

from vsc_robot.parts import SECTION, config_type


def field_units() -> dict[str, str]:
    """Dotted scenario field -> unit, of every registered kind's table fields that declare one."""
    import dataclasses

    out = {}
    for family, mods in _families().items():
        for kind, mod in mods.items():
            tp = config_type(mod)
            for f in dataclasses.fields(tp) if tp is not None else ():
                if f.metadata.get("unit"):
                    out[f"{SECTION[family]}.{kind}.{f.name}"] = f.metadata["unit"]
    return out


def _families() -> dict:
    from vsc_robot import estimators, laws

    return {"estimator": estimators.MODULES, "law": laws.MODULES}


def estimator_module(kind: str):
    """The module of a registered estimator kind (what the other modules ask about it)."""
    from vsc_robot.estimators import MODULES

    return MODULES[kind]


def law_module(kind: str):
    """The module of a registered law kind (what the other modules ask about it)."""
    from vsc_robot.laws import MODULES

    return MODULES[kind]

