"""Property-based fuzz (Hypothesis) of the scenario loader, the overrides and the controller protocol (issue 23).

The property, for any input: a valid result or one of the package's own one-line errors
(:class:`vsc_robot.errors.VscRobotError`, printed as one line, exit 2), never another exception, and
nothing written outside the output directory. The field names are drawn from the real scenario
dataclasses (and junk), the values from numbers at the edges of float64, strings, lists, nested tables,
so most examples reach the value checks rather than stop at the first unknown key. Fast: about 20 s.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tempfile
import typing
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vsc_robot import scenario
from vsc_robot.cli import main
from vsc_robot.errors import VscRobotError

BASE = scenario.SCENARIO_DIR / "oh1994_two_link.toml"
SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
                derandomize=True)  # the same examples on every run: a failure here reproduces


def _fields(cls, prefix: str = "") -> list[str]:
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            out += _fields(tp, f"{prefix}{f.name}.")
        else:
            out.append(prefix + f.name)
    return out


FIELDS = _fields(scenario.Scenario)
SECTIONS = sorted({f.split(".")[0] for f in FIELDS if "." in f})

edge_floats = st.sampled_from([0.0, -0.0, 1e-324, 5e-324, 1e-300, 1e-12, 1e-9, 1e-3, 0.5, 1.0, 2.5, 1e3, 1e6, 1e12,
                               1e200, 1e308, -1.0, -1e308, math.inf, -math.inf, math.nan])
scalars = st.one_of(edge_floats, st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**20, 10**20),
                    st.booleans(), st.text(max_size=12), st.sampled_from(["sgn", "sat", "high_gain", "oh1994",
                                                                          "cosine", "spline", "matched", "zero"]))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                       st.dictionaries(st.text(max_size=6), inner, max_size=3)),
                      max_leaves=12)
keys = st.one_of(st.sampled_from(FIELDS), st.sampled_from(SECTIONS), st.text(min_size=1, max_size=20),
                 st.sampled_from(FIELDS).map(lambda f: f + ".x"), st.sampled_from(["..", ".", "a..b", "plant."]))


def toml_value(v) -> str:
    """TOML text of a value (floats as TOML writes inf and nan; strings JSON-escaped, which TOML reads)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"


def scenario_text(tables: dict) -> str:
    lines = ['name = "fz"', "[sim]", "duration = 0.02"]  # short: a valid example is a quick run
    for section, body in tables.items():
        lines.append(f"[{json.dumps(section)}]" if section != "sim" else "")
        lines += [f"{json.dumps(k)} = {toml_value(v)}" for k, v in body.items()]
    return "\n".join(lines) + "\n"


def tree(root: Path) -> dict[str, str]:
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for d in dirnames:
            out[os.path.relpath(os.path.join(dirpath, d), root)] = "dir"
        for f in filenames:
            p = os.path.join(dirpath, f)
            out[os.path.relpath(p, root)] = hashlib.sha256(Path(p).read_bytes()).hexdigest()
    return out


def assert_one_line(exc: BaseException) -> None:
    """The package's own error, which the command line prints as one printable line (cli._one_line)."""
    from vsc_robot.cli import _one_line

    assert isinstance(exc, VscRobotError), f"{type(exc).__name__}: {exc}"
    shown = _one_line(exc)
    assert shown and "\n" not in shown and shown.isprintable(), repr(shown)


tables = st.dictionaries(st.sampled_from(SECTIONS),
                         st.dictionaries(st.one_of(st.sampled_from([f.split(".", 1)[1] for f in FIELDS if "." in f]),
                                                   st.text(min_size=1, max_size=8)), values, max_size=3),
                         max_size=3)


@settings(max_examples=150, **SETTINGS)
@given(tables)
def test_the_loader_gives_a_scenario_or_one_line(t):
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "fz.toml"
        f.write_text(scenario_text(t))
        try:
            scenario.load(f)
        except Exception as exc:  # noqa: BLE001 - the property: only the package's own errors
            assert_one_line(exc)


@settings(max_examples=60, **SETTINGS)
@given(st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_arbitrary_bytes_as_a_scenario_are_one_line(data):
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "fz.toml"
        f.write_bytes(data)
        try:
            scenario.load(f)
        except Exception as exc:  # noqa: BLE001
            assert_one_line(exc)


@settings(max_examples=200, **SETTINGS)
@given(st.dictionaries(keys, values, max_size=3))
def test_overrides_give_a_scenario_or_one_line(overrides):
    try:
        scenario.load(BASE, overrides)
    except Exception as exc:  # noqa: BLE001
        assert_one_line(exc)


@settings(max_examples=120, **SETTINGS)
@given(st.text(max_size=40))
def test_set_values_as_typed_on_the_command_line_parse_or_are_one_line(text):
    try:
        scenario.load(BASE, scenario.parse_overrides([f"estimator.eps={text}"]))
    except Exception as exc:  # noqa: BLE001
        assert_one_line(exc)


@settings(max_examples=25, **SETTINGS)
@given(tables)
def test_the_command_line_on_fuzzed_scenarios_writes_only_below_its_output_directory(tmp_path, t):
    with tempfile.TemporaryDirectory(dir=tmp_path) as d:
        root = Path(d)
        (root / "neighbour").mkdir()
        (root / "neighbour" / "notes.txt").write_text("mine")
        f = root / "fz.toml"
        f.write_text(scenario_text(t))
        before = tree(root)
        code = main(["run", str(f), "--no-recording", "--out", str(root / "out")])
        assert code in (0, 1, 2)
        after = tree(root)
        assert {k: v for k, v in after.items() if not k.startswith("out")} == before
        if code == 2:
            assert not (root / "out").exists() or list((root / "out").iterdir()) == []


# --------------------------------------------------------------------------- the controller protocol

junk = st.one_of(st.none(), st.integers(-3, 3), st.floats(), st.text(max_size=5), st.lists(st.floats(), max_size=4),
                 st.sampled_from([np.zeros(2), np.zeros(3), np.zeros((2, 2)), np.array([np.nan, 0.0]),
                                  np.array([1e308, 1e308]), np.array(["a", "b"]), object()]))


class Raises:
    def __array__(self, *args, **kwargs):
        raise RuntimeError("no array")


@settings(max_examples=60, **SETTINGS)
@given(torque=st.one_of(junk, st.just(Raises()), st.just([0.0, 0.0])),
       names=st.one_of(st.none(), junk, st.lists(st.text(max_size=4), max_size=3)),
       signals=st.one_of(st.none(), junk, st.just(Raises())),
       info=st.one_of(st.none(), junk, st.dictionaries(st.text(max_size=3), junk, max_size=2)),
       raise_at=st.one_of(st.none(), st.sampled_from([ValueError, KeyboardInterrupt, SystemExit, ArithmeticError])))
def test_any_controller_gives_a_trajectory_or_one_line(torque, names, signals, info, raise_at):
    import vsc_robot
    from vsc_robot.trajectory import Trajectory

    class Fuzzed:
        def __call__(self, t, q_meas):
            if raise_at is not None and t > 0.001:
                raise (raise_at(0) if raise_at is SystemExit else raise_at("fuzz"))
            return torque

    c = Fuzzed()
    for attr, v in (("signal_names", names), ("signals", signals), ("signal_info", info)):
        if v is not None:
            setattr(c, attr, v)
    s = scenario.load(BASE, {"sim.duration": 0.003})
    try:
        traj = vsc_robot.run_controller(s, c)
    except KeyboardInterrupt:
        assert raise_at is KeyboardInterrupt  # a Ctrl-C the controller raises goes on: it is the user's
        return
    except Exception as exc:  # noqa: BLE001
        assert_one_line(exc)
        return
    assert isinstance(traj, Trajectory) and np.isfinite(traj.tau_cmd).all()


@pytest.mark.parametrize("text", ["", "x = ", "[[[", "name = 'a'\n" * 2, "\x00", "name = 1e999"])
def test_a_few_broken_files_by_hand(tmp_path, text):
    f = tmp_path / "b.toml"
    f.write_text(text)
    with pytest.raises(VscRobotError) as info:
        scenario.load(f)
    assert_one_line(info.value)
