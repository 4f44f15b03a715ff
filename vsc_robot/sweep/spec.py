"""What a sweep is: its declaration (``[sweep]``, ``--grid``), the grid's runs and the fixed names of its outputs."""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass
from typing import Any

from vsc_robot import outputs
from vsc_robot.errors import ScenarioError
from vsc_robot.scenario import Scenario, apply_overrides, from_dict
from vsc_robot.typed_toml import parse_value


SWEEP_KEYS = ("grid", "parallel", "name", "keep", "batch")
#: What a sweep keeps of each run (each level includes the ones before it):
#: metrics.json + scenario.json; + trajectory.npz (and the overlay sweep.rrd); + each run's recording.rrd.
KEEP_LEVELS = ("metrics", "trajectories", "recordings")
#: ``keep = "auto"``: recordings while the sweep's files stay below the first bound, trajectories below the second.
AUTO_KEEP_BYTES = (256 << 20, 1 << 30)
#: Where sweeps go under the output root (never beside single runs, which go to OUT/<run-name>/).
SWEEPS_DIR = "sweeps"
DEFAULT_BATCH = 8
#: Logs of one lockstep batch stay below this (they are held until the batch is written).
BATCH_LOG_BYTES = 1 << 30
EXECUTORS = ("local", "dask")
#: Metric columns printed in the terminal summary (summary.csv holds them all).
PRINT_METRICS = ("tracking_error_max", "tracking_error_rms", "peak_torque", "saturated_fraction", "reaching_time")
#: Files a reused run must have, checked against its manifest (per keep level: :func:`run_files`).
RUN_FILES = ("scenario.json", "metrics.json", "trajectory.npz")


def run_files(keep: str) -> tuple[str, ...]:
    """The files a run kept at level ``keep`` has (besides its manifest)."""
    return {"metrics": RUN_FILES[:2], "trajectories": RUN_FILES, "recordings": RUN_FILES + ("recording.rrd",)}[keep]
LOCK_NAME = ".sweep.lock"
#: What a sweep directory may hold; a directory with anything else is not taken for a sweep's.
SWEEP_ENTRIES = re.compile(r"^(?:runs|figures|summary\.csv|sweep\.json|sweep\.rrd|\.sweep\.lock|"
                           r"benchmark\.(?:csv|md|rrd|json)|benchmark_(?:heatmap|pareto)\.png)$")


# --------------------------------------------------------------------------- declaration


@dataclass(frozen=True)
class SweepSpec:
    """What to sweep (validated).

    Attributes:
        grid: (dotted field, values) pairs in sweep order; the runs are their cartesian product,
            the last field varying fastest.
        parallel: Worker processes for the local executor (0 = one per core).
        name: Sweep directory name ("" = the base scenario's name).
        keep: What to keep of each run: a level of :data:`KEEP_LEVELS`, or ``"auto"`` (recordings
            while the sweep writes under 256 MiB, trajectories under 1 GiB, else metrics; printed).
        batch: At most this many runs per lockstep batch (1 = every run alone).
    """

    grid: tuple[tuple[str, tuple[Any, ...]], ...]
    parallel: int = 0
    name: str = ""
    keep: str = "auto"
    batch: int = DEFAULT_BATCH


def linspace_values(a: float, b: float, k: int) -> list[float]:
    """K evenly spaced values from a to b inclusive, rounded to 12 significant digits.

    The rounding makes ``0:1.2:7`` give 0.2, 0.4, ... rather than 0.19999999999999998,
    so run names, summary rows and resumed scenarios compare equal.
    """
    if k == 1:
        return [float(a)]
    return [float(f"{a + (b - a) * i / (k - 1):.12g}") for i in range(k)]


def parse_values(text: str, where: str) -> list[Any]:
    """Values of one grid axis: ``A:B:K`` (K evenly spaced, both ends included) or ``v1,v2,...``.

    Args:
        text: The spec, e.g. ``"0:1.2:7"`` or ``"0.02,0.01,0.005"``.
        where: Field name for error messages.

    Returns:
        The values (numbers, booleans or strings, parsed like ``--set`` values).
    """
    text = text.strip()
    if not text:
        raise ScenarioError(f"{where}: empty grid; expected A:B:K (K evenly spaced values) or v1,v2,...")
    if ":" in text:
        parts = text.split(":")
        try:
            if len(parts) != 3:
                raise ValueError
            a, b, k_text = float(parts[0]), float(parts[1]), parts[2].strip()
            k = int(k_text)
        except ValueError:
            raise ScenarioError(f"{where}: grid {text!r}: expected A:B:K with numbers A, B and an integer "
                                f"count K >= 1, e.g. 0:1.2:7") from None
        if k < 1 or not (math.isfinite(a) and math.isfinite(b)):
            raise ScenarioError(f"{where}: grid {text!r}: K must be an integer >= 1 and A, B finite")
        if k == 1 and a != b:
            raise ScenarioError(f"{where}: grid {text!r}: K = 1 needs A == B (or use a value list)")
        return linspace_values(a, b, k)
    values = [parse_value(v.strip()) for v in text.split(",")]
    if any(isinstance(v, str) and not v for v in values):
        raise ScenarioError(f"{where}: grid {text!r}: empty value in the list")
    return values


def parse_grid_arg(item: str) -> tuple[str, list[Any]]:
    """Parses one ``--grid FIELD=SPEC`` argument."""
    if "=" not in item:
        raise ScenarioError(f"--grid {item}: expected FIELD=A:B:K or FIELD=v1,v2,..., e.g. plant.payload=0:1.2:7")
    key, spec = item.split("=", 1)
    key = key.strip()
    return key, parse_values(spec, key)


def _flatten_grid(table: dict, prefix: str) -> list[tuple[str, Any]]:
    # TOML turns an unquoted ``plant.payload = [...]`` into nested tables; accept both spellings.
    out = []
    for k, v in table.items():
        dotted = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.extend(_flatten_grid(v, dotted))
        else:
            out.append((dotted, v))
    return out


def _check_axis(dotted: str, values: Any, where: str) -> tuple[Any, ...]:
    if isinstance(values, str):
        values = parse_values(values, where)
    if not isinstance(values, list):
        raise ScenarioError(f"{where}: expected a list of values or an \"A:B:K\" string, got {values!r}")
    if not values:
        raise ScenarioError(f"{where}: empty list; give at least one value")
    seen = []
    for v in values:
        if v in seen:
            raise ScenarioError(f"{where}: duplicate value {v!r} (each grid point must be distinct)")
        seen.append(v)
    # Unknown field names fail here, naming the field, before anything runs.
    apply_overrides({}, {dotted: values[0]})
    return tuple(values)


def parse_sweep_table(table: Any) -> SweepSpec:
    """Validates a ``[sweep]`` table from a scenario file.

    Args:
        table: The raw mapping (``grid``, ``parallel``, ``name``, ``keep``, ``batch``).

    Returns:
        The spec. Raises ScenarioError naming the offending ``sweep.*`` field.
    """
    if not isinstance(table, dict):
        raise ScenarioError(f"sweep: expected a table, got {table!r}")
    if "record" in table:
        raise ScenarioError("sweep.record: replaced by sweep.keep = 'recordings' | 'trajectories' | 'metrics' | 'auto'")
    unknown = sorted(set(table) - set(SWEEP_KEYS))
    if unknown:
        raise ScenarioError(f"sweep.{unknown[0]}: unknown key (allowed: {', '.join(SWEEP_KEYS)})")
    raw_grid = table.get("grid", {})
    if not isinstance(raw_grid, dict):
        raise ScenarioError(f"sweep.grid: expected a table of FIELD = [values] or \"A:B:K\", got {raw_grid!r}")
    grid = tuple((dotted, _check_axis(dotted, v, f"sweep.grid.{dotted}")) for dotted, v in _flatten_grid(raw_grid, ""))
    parallel = table.get("parallel", 0)
    if isinstance(parallel, bool) or not isinstance(parallel, int) or parallel < 0:
        raise ScenarioError(f"sweep.parallel: must be an integer >= 0 (0 = one per core), got {parallel!r}")
    name = table.get("name", "")
    if not isinstance(name, str):
        raise ScenarioError(f"sweep.name: expected a string, got {name!r}")
    _check_name(name, "sweep.name")
    keep = table.get("keep", "auto")
    _check_keep(keep, "sweep.keep")
    batch = table.get("batch", DEFAULT_BATCH)
    _check_batch(batch, "sweep.batch")
    return SweepSpec(grid=grid, parallel=parallel, name=name, keep=keep, batch=batch)


def _check_keep(keep: Any, where: str) -> None:
    if keep not in (*KEEP_LEVELS, "auto"):
        raise ScenarioError(f"{where}: must be one of {', '.join(repr(k) for k in (*KEEP_LEVELS, 'auto'))} "
                            f"(got {keep!r})")


def _check_batch(batch: Any, where: str) -> None:
    if isinstance(batch, bool) or not isinstance(batch, int) or not 1 <= batch <= 256:
        raise ScenarioError(f"{where}: must be an integer in [1, 256] (runs per lockstep batch; 1 = each run "
                            f"alone), got {batch!r}")


def _check_name(name: str, where: str) -> None:
    if name and not outputs.is_safe_name(name):
        raise ScenarioError(f"{where}: must be {outputs.NAME_RULE} (got {name!r})")


# --------------------------------------------------------------------------- planning


@dataclass(frozen=True)
class PlannedRun:
    """One grid point, resolved.

    Attributes:
        name: Run directory name under ``runs/``.
        point: Swept field -> value for this run.
        scenario: The validated scenario (base + ``--set`` overrides + the point).
        controller: A user's controller, ``FILE.py:NAME`` (:func:`vsc_robot.testbed.load_controller`), run
            instead of the scenario's estimator + law; None: the scenario's own composition.
    """

    name: str
    point: dict
    scenario: Scenario
    controller: str | None = None


def plan(raw: dict, grid: tuple[tuple[str, tuple[Any, ...]], ...], overrides: dict | None = None) -> list[PlannedRun]:
    """The cartesian product of ``grid`` as validated scenarios.

    Args:
        raw: Base scenario mapping (without its ``[sweep]`` table).
        grid: (dotted field, values) pairs.
        overrides: Applied to every run (``--set``); may not name a swept field.

    Returns:
        One planned run per grid point, the last axis varying fastest. Every scenario is
        validated here, so an invalid grid value fails before any run starts.
    """
    from vsc_robot.run import run_name

    overrides = overrides or {}
    fields_ = [f for f, _ in grid]
    dup = sorted({f for f in fields_ if fields_.count(f) > 1})
    if dup:
        raise ScenarioError(f"{dup[0]}: swept twice; give each field one grid")
    both = sorted(set(fields_) & set(overrides))
    if both:
        raise ScenarioError(f"{both[0]}: both swept (grid) and set (--set); drop one")
    base = from_dict(apply_overrides(raw, overrides))
    runs = []
    for combo in itertools.product(*(vals for _, vals in grid)):
        point = dict(zip(fields_, combo))
        try:
            s = from_dict(apply_overrides(raw, {**overrides, **point}))
        except ScenarioError as exc:
            where = ", ".join(f"{k}={v!r}" for k, v in point.items())
            raise ScenarioError(f"{exc} [grid point {where}]") from None
        # Name and tabulate the validated values (0 from the command line is 0.0, as in a file).
        resolved = s.to_dict()
        point = {k: _lookup(resolved, k) for k in point}
        runs.append(PlannedRun(run_name(base, point), point, s))
    names = [r.name for r in runs]
    if len(set(names)) != len(names):
        # run_name keeps only the last part of each dotted name; spell fields out in full when that clashes.
        runs = [PlannedRun(run_name(base, {k.replace(".", "_"): v for k, v in r.point.items()}), r.point, r.scenario)
                for r in runs]
        names = [r.name for r in runs]
        if len(set(names)) != len(names):
            clash = next(n for n in names if names.count(n) > 1)
            raise ScenarioError(f"sweep.grid: two grid points give the same run name {clash!r}; "
                                "use values that format differently")
    return runs


def _lookup(tree: dict, dotted: str) -> Any:
    for part in dotted.split("."):
        tree = tree[part]
    return tree
