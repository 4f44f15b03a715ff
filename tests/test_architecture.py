"""Structural rules of the design card, checked on the source."""

import ast
import inspect
from pathlib import Path

import pytest

from vsc_robot import estimators, laws
from vsc_robot.controller import Composition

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
    for f in PKG.rglob("*.py"):
        mods = imports_of(f)
        if "mujoco" in mods:
            assert f.name == "plant.py", f
        if "pinocchio" in mods:
            assert f.name == "nominal.py", f
        if "dm_control" in mods:
            assert f.name in ("models.py", "env.py"), f
        if "dm_env" in mods:
            assert f.name == "env.py", f


def test_env_only_orchestrates_the_plant_and_sensor():
    # Like dm_control's Environment.step: no physics of its own, no reach into the simulator's buffers.
    tree = ast.parse((PKG / "env.py").read_text())
    attrs = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    assert not attrs & {"data", "model", "mj_step", "mj_forward", "actuator_force"}
    assert "mujoco" not in imports_of(PKG / "env.py")


def test_controller_sees_time_and_positions_only():
    params = list(inspect.signature(Composition.__call__).parameters)
    assert params == ["self", "t", "q_meas"]
    for f in [PKG / "controller.py", *(PKG / "laws").glob("*.py"), *(PKG / "estimators").glob("*.py")]:
        tree = ast.parse(f.read_text())
        imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        assert not {m for m in imported if m.split(".")[0] == "mujoco" or m == "vsc_robot.plant"}, f
        names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
        assert not names & {"qvel", "qpos", "mujoco"}, f


def test_only_true_velocity_reads_the_plant_velocity_and_says_so():
    # Every estimator's kernel takes measured positions; only true_velocity takes the plant's velocity.
    for kind, mod in estimators.MODULES.items():
        params = list(inspect.signature(mod.update.py_func).parameters)
        reads = getattr(mod, "READS_TRUE_STATE", False)
        assert ("qd_true" in params) == reads == (kind == "true_velocity"), kind
        if reads:
            assert "NOT REALIZABLE" in mod.__doc__
    assert set(estimators.KINDS) == set(estimators.MODULES)
    assert set(laws.KINDS) == set(laws.MODULES)


def test_every_part_module_declares_rows_and_signals():
    for mod in [*estimators.MODULES.values(), *laws.MODULES.values()]:
        assert hasattr(mod, "ROWS") and hasattr(mod, "SIGNALS"), mod
        for name in mod.SIGNALS:
            assert name in mod.ROWS._fields, (mod, name)


def test_the_numba_cache_is_keyed_on_every_source_file(tmp_path):
    # Numba does not invalidate a kernel when a function it inlines from another file changes; the package
    # points numba at a cache directory named after all its sources, so an edit anywhere starts afresh.
    import os
    import shutil

    import vsc_robot

    assert os.environ["NUMBA_CACHE_DIR"].endswith(f"numba-{vsc_robot.source_digest(PKG)}")
    copy = tmp_path / "vsc_robot"
    shutil.copytree(PKG, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = vsc_robot.source_digest(copy)
    sensor = copy / "sensor.py"
    sensor.write_text(sensor.read_text().replace("y = y + st[ROWS.bias, i]", "y = y - st[ROWS.bias, i]"))
    assert vsc_robot.source_digest(copy) != before


def _package_import_graph() -> dict[str, set[str]]:
    """Module -> the package modules it imports, lazy (in-function) imports included."""
    modules = {}
    for f in PKG.rglob("*.py"):
        parts = f.relative_to(PKG.parent).with_suffix("").parts
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    graph = {}
    for name, f in modules.items():
        out = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("vsc_robot"):
                for a in node.names:
                    sub = f"{node.module}.{a.name}"
                    out.add(sub if sub in modules else node.module)
            elif isinstance(node, ast.Import):
                out |= {a.name for a in node.names if a.name.startswith("vsc_robot")}
        graph[name] = {m for m in out if m in modules and m not in (name, "vsc_robot")}
    return graph


def test_the_package_imports_run_one_way():
    # No circle, not even through a function-level import: each module has a floor below it (e.g. cliargs under
    # cli and sweep, scenario_nominal under build, design and tuning). The package's __init__ is left out: it
    # only forwards the public names.
    graph = _package_import_graph()
    graph.pop("vsc_robot", None)
    state: dict[str, int] = {}

    def visit(m, trail):
        state[m] = 1
        for dep in sorted(graph.get(m, ())):
            if state.get(dep) == 1:
                raise AssertionError("import circle: " + " -> ".join(trail[trail.index(dep):] + [dep]))
            if dep not in state:
                visit(dep, trail + [dep])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert {"vsc_robot.cli", "vsc_robot.sweep", "vsc_robot.build", "vsc_robot.design"} <= set(graph)


def test_the_readme_module_table_names_every_module():
    # The README's "module | role" table is the map a new reader uses: a module missing from it is hidden.
    readme = (PKG.parent / "README.md").read_text()
    table = readme[readme.index("| module | role |"):]
    table = table[:table.index("\n\n")]
    import re

    named = set(re.findall(r"`([\w/]+(?:\.py)?)`", table))
    expected = {f.name for f in PKG.glob("*.py") if f.name != "__init__.py"}
    expected |= {f"{d.name}/" for d in PKG.iterdir() if d.is_dir() and (d / "__init__.py").exists()}
    assert not expected - named, sorted(expected - named)


# ------------------------------------------------------------------ part contracts, checked at registration


def _fake_part(**overrides):
    import types

    import numba

    from vsc_robot.layout import rows

    def update(k, st, mat, q_meas, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
        pass

    mod = types.SimpleNamespace(__name__="fake_estimator", ROWS=rows("FakeRows", "a", "b", "c"), SIGNALS=("a", "b"),
                                prepare=lambda p, n, h: None, reset=lambda *a: None, update=numba.njit(update))
    for k, v in overrides.items():
        setattr(mod, k, v)
    return mod


def test_every_shipped_part_keeps_the_loops_contracts():
    from vsc_robot import estimators, laws, parts

    parts.check_registry("estimator", estimators.MODULES)
    parts.check_registry("law", laws.MODULES)
    parts.check_registry("estimator", {"fake": _fake_part()})  # the fake is a valid part as built


@pytest.mark.parametrize("broken, message", [
    ({"SIGNALS": ("a", "c")}, r"SIGNALS \('a', 'c'\) must be consecutive rows of ROWS"),
    ({"SIGNALS": ("b", "a")}, r".*must be consecutive rows of ROWS, in that order"),
    ({"SIGNALS": ("zz",)}, r"SIGNALS \['zz'\] are not rows of ROWS"),
    ({"ROWS": None}, r"no ROWS row declaration"),
    ({"reset": None}, r"no reset\(\) function"),
    ({"update": lambda k, st, mat, q_meas, e1_hat, e2_hat: None}, r"update\(.*\) must take"),
])
def test_a_part_that_breaks_a_contract_is_named_at_registration(broken, message):
    from vsc_robot import parts

    with pytest.raises(parts.PartContractError, match=r"estimator 'fake' \(fake_estimator\): " + message):
        parts.check_registry("estimator", {"fake": _fake_part(**broken)})


def test_the_fast_tiers_measured_slow_list_names_real_tests():
    # tests/conftest.py moves the measured slow tests to the slow tier by name: a renamed test would
    # silently come back to the fast tier, so every name must still be a test function.
    import conftest

    defined = set()
    for f in (PKG.parent / "tests").glob("test_*.py"):
        defined |= {n.name for n in ast.walk(ast.parse(f.read_text())) if isinstance(n, ast.FunctionDef)}
    assert conftest.SLOW_MEASURED - defined == set()
