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
    # Every estimator's kernel has the one signature (qd_true a named input of all); only true_velocity reads the
    # plant's velocity, and it says so (READS_TRUE_STATE, NOT REALIZABLE in its docstring).
    from vsc_robot.parts import _reads_name

    for kind, mod in estimators.MODULES.items():
        assert "qd_true" in inspect.signature(mod.update.py_func).parameters, kind
        reads = getattr(mod, "READS_TRUE_STATE", False)
        assert _reads_name(mod.update.py_func, "qd_true") == reads == (kind == "true_velocity"), kind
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

    def update(k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
        pass

    mod = types.SimpleNamespace(__name__="fake_estimator", ROWS=rows("FakeRows", "a", "b", "c"), SIGNALS=("a", "b"),
                                prepare=lambda p, n, h: None, reset=lambda *a: None, update=numba.njit(update),
                                from_config=lambda config, s, nominal, path, rules: None, lag=lambda s: 0.0)
    for k, v in overrides.items():
        setattr(mod, k, v)
    return mod


def test_every_shipped_part_keeps_the_loops_contracts():
    from vsc_robot import estimators, laws, parts

    parts.check_registry("estimator", estimators.MODULES)
    parts.check_registry("law", laws.MODULES)
    parts.check_registry("estimator", {"fake": _fake_part()})  # the fake is a valid part as built


def _reads_the_true_velocity(k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat):
    for i in range(q_meas.shape[0]):
        e2_hat[i] = qd_true[i] - theta_d_dot[i]


@pytest.mark.parametrize("broken, message", [
    ({"SIGNALS": ("a", "c")}, r"SIGNALS \('a', 'c'\) must be consecutive rows of ROWS"),
    ({"SIGNALS": ("b", "a")}, r".*must be consecutive rows of ROWS, in that order"),
    ({"SIGNALS": ("zz",)}, r"SIGNALS \['zz'\] are not rows of ROWS"),
    ({"ROWS": None}, r"no ROWS row declaration"),
    ({"reset": None}, r"no reset\(\) function"),
    ({"update": lambda k, st, mat, q_meas, e1_hat, e2_hat: None}, r"update\(.*\) must take"),
    ({"lag": None}, r"no lag \(the part must state lag\(s\)"),
    ({"update": _reads_the_true_velocity}, r"update reads qd_true \(the plant's true velocity\) but the module does "
                                           r"not say READS_TRUE_STATE = True"),
    ({"from_config": None}, r"no from_config \(the part must state from_config\(config, s, nominal, path, rules\)"),
])
def test_a_part_that_breaks_a_contract_is_named_at_registration(broken, message):
    from vsc_robot import parts

    if "update" in broken and broken["update"] is _reads_the_true_velocity:  # the same kernel, said loudly, is valid
        parts.check_registry("estimator", {"fake": _fake_part(update=_reads_the_true_velocity, READS_TRUE_STATE=True)})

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


# --------------------------------------------------------------------------- no kind names outside the parts

PART_FOLDERS = ("estimators", "laws", "paths")


def kind_branches(source: str, kinds: frozenset) -> list[tuple[int, str]]:
    """(line, kind) of every place the source branches on a part kind by its name.

    The rule: a comparison (``==``, ``!=``, ``in``, ``not in``, chained or not) with a string literal that
    is a registered kind name on either side, or inside a literal tuple/list/set on either side; a
    ``match`` case on such a literal; and a dict literal keyed by two or more kind names that is looked
    up at once (``{...}[kind]``, ``{...}.get(kind)``: a dispatch table). A kind name elsewhere (a label,
    a default value, a message) is not a branch.
    """
    def names(node) -> list[str]:
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in kinds:
            return [node.value]
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
            return [n for elt in node.elts for n in names(elt)]
        return []

    def dispatch_table(node) -> list[str]:
        if isinstance(node, ast.Dict):
            keys = [k.value for k in node.keys if isinstance(k, ast.Constant) and k.value in kinds]
            return keys if len(keys) >= 2 else []
        return []

    hits = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Compare):
            for side in (node.left, *node.comparators):
                hits += [(node.lineno, n) for n in names(side)]
        elif isinstance(node, ast.match_case):
            for sub in ast.walk(node.pattern):
                if isinstance(sub, ast.MatchValue):
                    hits += [(node.pattern.lineno, n) for n in names(sub.value)]
        elif isinstance(node, ast.Subscript):
            hits += [(node.lineno, n) for n in dispatch_table(node.value)]
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get"):
            hits += [(node.lineno, n) for n in dispatch_table(node.func.value)]
    return hits


def _registered_kinds() -> frozenset:
    from vsc_robot import registry

    return frozenset(registry.ESTIMATOR_KINDS + registry.LAW_KINDS + registry.PATH_KINDS)


def test_no_module_outside_the_part_folders_branches_on_a_kind_name():
    # A part module is the one home of everything about its kind: every other module asks the part (its
    # properties: lag, peaking_time, accel_authority, error_time_constant, SLIDING, HAS_DESIGN, ...).
    kinds = _registered_kinds()
    found = []
    for f in sorted(PKG.rglob("*.py")):
        rel = f.relative_to(PKG)
        if rel.parts[0] in PART_FOLDERS:
            continue
        found += [f"{rel}:{line}: {kind!r}" for line, kind in kind_branches(f.read_text(), kinds)]
    assert not found, "modules that branch on a part kind by name (ask the part instead):\n" + "\n".join(found)


@pytest.mark.parametrize("planted", [
    'if s.estimator.kind == "levant":\n    pass\n',
    'x = "robust_torque" != law\n',
    'ok = kind in ("high_gain", "ehgo")\n',
    'ok = kind not in ["cosine"]\n',
    'x = {"eso": 1, "kalman": 2}.get(kind)\n',
    'x = {"oh1994": 1, "pd_gravity": 2}[law]\n',
    'match kind:\n    case "spline":\n        pass\n',
])
def test_the_kind_name_rule_finds_a_planted_branch(planted):
    assert kind_branches(planted, _registered_kinds())


def test_the_kind_name_rule_leaves_labels_and_messages_alone():
    ok = ('LABELS = {"oh1994": {"controller.law": "oh1994"}}\nlaw = "oh1994"\n'
          'raise ValueError("kind must be \'levant\'")\nif kind == other:\n    pass\nx = kind in KINDS\n')
    assert kind_branches(ok, _registered_kinds()) == []


def test_a_law_that_does_not_state_a_property_is_named_at_registration():
    import types

    from vsc_robot import laws, parts

    real = laws.MODULES["pd_gravity"]
    fake = types.SimpleNamespace(**{k: getattr(real, k) for k in dir(real) if not k.startswith("__")})
    fake.__name__ = "fake_law"
    parts.check_registry("law", {"fake": fake})  # a copy of a shipped law is a valid law
    del fake.SLIDING
    with pytest.raises(parts.PartContractError, match=r"law 'fake' \(fake_law\): no SLIDING \(the part must state"):
        parts.check_registry("law", {"fake": fake})


def _command_without_model_input(k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau,
                                 d_model):
    for i in range(tau.shape[0]):
        tau[i] = g0[i]


def test_a_law_whose_command_never_writes_the_model_input_is_named_at_registration():
    import types

    from vsc_robot import laws, parts

    real = laws.MODULES["pd_gravity"]
    fake = types.SimpleNamespace(**{k: getattr(real, k) for k in dir(real) if not k.startswith("__")})
    fake.__name__ = "fake_law"
    fake.command = _command_without_model_input
    with pytest.raises(parts.PartContractError, match=r"law 'fake' \(fake_law\): command never writes d_model"):
        parts.check_registry("law", {"fake": fake})
