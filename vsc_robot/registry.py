"""The part kinds: one list per family, the one place a new kind is registered.

A kind's name is its module's name in the family's folder (``estimators/<kind>.py``, ``laws/<kind>.py``,
``paths/<kind>.py``). Everything else is derived from these lists: the scenario's checks of ``estimator.kind``
and ``controller.law``, each family's ``MODULES`` and kind codes, the compiled dispatch (a numba overload that
picks the module by its code, see ``estimators.update_of``), the contract checks at import
(:func:`vsc_robot.parts.check_registry`) and the tests' pair matrix. This module imports nothing, so the
scenario loader can read it without loading numba.

Adding a kind: write its module (see ``docs/extending.md``), add its name here, and test it.
"""

from __future__ import annotations

#: Desired paths (``path.kind``).
PATH_KINDS: tuple[str, ...] = ("cosine", "quintic", "spline")
#: Velocity estimators (``estimator.kind``); the code of a kind is its index here.
ESTIMATOR_KINDS: tuple[str, ...] = ("high_gain", "finite_difference", "levant", "eso", "kalman", "true_velocity",
                                    "ehgo")
#: Control laws (``controller.law``); the code of a kind is its index here.
LAW_KINDS: tuple[str, ...] = ("oh1994", "super_twisting", "pd_gravity", "computed_torque", "robust_torque")


def load_modules(package: str, kinds: tuple[str, ...]) -> dict:
    """kind -> the module ``<package>.<kind>``, in the list's order."""
    import importlib

    return {kind: importlib.import_module(f"{package}.{kind}") for kind in kinds}
