"""Structural rules of the design card, checked on the source."""

import ast
import inspect
from pathlib import Path

from vsc_robot.controller import SlidingModeBatch, SlidingModeController

PKG = Path(__file__).resolve().parents[1] / "vsc_robot"


def imports_of(path):
    mods = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            mods |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            mods.add(node.module.split(".")[0])
    return mods


def test_only_plant_imports_mujoco_and_only_nominal_imports_pinocchio():
    for f in PKG.glob("*.py"):
        mods = imports_of(f)
        if "mujoco" in mods:
            assert f.name == "plant.py", f
        if "pinocchio" in mods:
            assert f.name == "nominal.py", f
        if "dm_control" in mods:
            assert f.name == "models.py", f


def test_controller_sees_time_and_positions_only():
    params = list(inspect.signature(SlidingModeController.__call__).parameters)
    assert params == ["self", "t", "q_meas"]
    for method in (SlidingModeBatch.__call__, SlidingModeBatch.step):  # the lockstep form: (R, n) positions
        assert list(inspect.signature(method).parameters) == ["self", "t", "q_meas"]
    src = (PKG / "controller.py").read_text()
    for forbidden in ("qvel", "mujoco", "plant"):
        assert forbidden not in src, forbidden
