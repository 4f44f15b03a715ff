"""What a sweep leaves: the summary table (CSV and printed), the overlay recording, and the check that an
earlier run on disk is complete and is this run (resume)."""

from __future__ import annotations

import csv
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from vsc_robot import outputs
from vsc_robot.scenario import Scenario
from vsc_robot.sweep.spec import PRINT_METRICS, PlannedRun, run_files
from vsc_robot.sweep.workers import Outcome


@dataclass(frozen=True)
class SweepResult:
    """What a sweep produced.

    Attributes:
        name: Sweep name.
        directory: ``OUT/<sweep-name>``.
        fields: Swept dotted fields, in grid order.
        rows: Summary rows (as in summary.csv), in grid order.
        outcomes: One per run, in grid order.
        n_executed: Runs executed by this call.
        n_skipped: Runs reused from an earlier, interrupted call.
        wall_time_s: Wall-clock seconds of the whole sweep.
    """

    name: str
    directory: Path
    fields: tuple[str, ...]
    rows: list[dict]
    outcomes: list[Outcome]
    n_executed: int
    n_skipped: int
    wall_time_s: float

    @property
    def n_failed(self) -> int:
        """Runs whose status is not ok."""
        return sum(o.status != "ok" for o in self.outcomes)

    @property
    def n_steps(self) -> int:
        """Control steps simulated by this call, over all runs."""
        return sum(o.n_steps for o in self.outcomes)


def _cell(v: Any) -> Any:
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    return "" if v is None else v


def summary_rows(planned: list[PlannedRun], outcomes: list[Outcome]) -> tuple[list[str], list[dict]]:
    """Columns and rows of the summary: run, swept values, status, reason, flattened metrics."""
    from vsc_robot.metrics import flatten

    swept = list(planned[0].point) if planned else []
    metric_cols: list[str] = []
    rows = []
    for p, o in zip(planned, outcomes):
        flat = flatten(o.metrics) if o.metrics else {}
        for k in flat:
            if k not in metric_cols and k not in swept:
                metric_cols.append(k)
        rows.append({"run": p.name, **{k: _cell(v) for k, v in p.point.items()}, "status": o.status,
                     "reason": o.reason, **{k: _cell(v) for k, v in flat.items() if k not in swept}})
    return ["run", *swept, "status", "reason", *metric_cols], rows


def _atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    with outputs.atomic_file(path) as tmp:
        write(tmp)


def write_summary_csv(path: Path, columns: list[str], rows: list[dict]) -> None:
    """Writes the summary atomically (temporary name, then rename)."""
    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=columns, restval="")
            w.writeheader()
            w.writerows(rows)

    _atomic_write(path, write)


def read_summary_csv(path: str | Path) -> list[dict]:
    """The rows of a summary.csv (all values as strings)."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


#: Metric columns of the terminal table (summary.csv holds them all; ``--wide`` prints them all).
TABLE_METRICS = ("ultimate_tracking_error", "tracking_error_max", "peak_torque", "saturated_fraction", "reaching_time")


def _is_metric_column(c: str, metrics: tuple[str, ...]) -> bool:
    return any(c == m or (c.startswith(m + "_") and c[len(m) + 1:].isdigit()) for m in metrics)


def format_table(rows: list[dict], fields: list[str], wide: bool = False, torque_limited: bool = False) -> str:
    """The terminal summary: swept values, status, key metrics (all metrics if ``wide``), reason.

    Headers carry units (``tracking_error_max_1 (rad)``); an ok run's null reaching time prints as
    :data:`vsc_robot.tables.NEVER_REACHED` (as ``vsc-robot run`` says it), its other null metrics as ``-``;
    ``torque_limited_fraction`` is shown when ``torque_limited`` (the runs have a ``plant.torque_limit``) or
    some run reached a limit.
    """
    from vsc_robot import tables

    if not rows:
        return "(no runs)"
    all_cols = list(dict.fromkeys(k for r in rows for k in r))
    if wide:
        cols = [c for c in all_cols if c != "reason"]
    else:
        limited = torque_limited or any(_float_or_zero(r.get("torque_limited_fraction")) > 0 for r in rows)
        metrics = TABLE_METRICS + (("torque_limited_fraction",) if limited else ())
        keep = [c for m in metrics for c in all_cols if _is_metric_column(c, (m,))]
        cols = ["run", *fields, "status", *keep]
    cols.append("reason")

    def fmt(r: dict, c: str) -> str:
        v = r.get(c, "")
        if v in ("", None) and r.get("status") == "ok" and c not in ("reason", *fields):
            return tables.NEVER_REACHED if c in ("reaching_time", "reaching_time_estimate") else "-"
        return tables.number(v)

    return tables.render([tables.header(c) for c in cols], [[fmt(r, c) for c in cols] for r in rows])


def _float_or_zero(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return 0.0


def _write_overlay(sweep_dir: Path, sweep_name: str, planned: list[PlannedRun], outcomes: list[Outcome]) -> Path | None:
    """sweep.rrd with every ok run overlaid, if the recording module provides it."""
    from vsc_robot import recording
    from vsc_robot.metrics import flatten
    from vsc_robot.trajectory import Trajectory

    writer = getattr(recording, "write_sweep_recording", None)
    if writer is None:
        return None
    runs = []
    for p, o in zip(planned, outcomes):
        npz = sweep_dir / "runs" / p.name / "trajectory.npz"
        if o.status == "ok" and npz.is_file():
            # Run names are unique and share the base name: the rest is a unique, short label.
            label = p.name.split("__", 1)[-1]
            flat = flatten(o.metrics)
            info = {**p.point, **{k: v for k, v in flat.items() if any(
                k == m or (k.startswith(m + "_") and k[len(m) + 1:].isdigit()) for m in PRINT_METRICS)}}
            try:
                traj = Trajectory.load(npz)
            except Exception as exc:  # noqa: BLE001 - damaged after it was checked: leave it out, say so
                print(f"sweep {sweep_name}: {npz} is unreadable ({type(exc).__name__}: {exc}); left out of "
                      "sweep.rrd", file=sys.stderr)
                continue
            runs.append((label, traj, info))
    if not runs:
        return None
    path = sweep_dir / "sweep.rrd"
    with outputs.atomic_file(path) as tmp, outputs.recording_errors(path):
        writer(tmp, runs, name=sweep_name)
    return path


def completed_metrics(run_dir: Path, s: Scenario, keep: str, controller: str | None = None) -> dict | None:
    """metrics.json of a complete, valid earlier run of ``s`` in ``run_dir``, else None.

    Valid means: every file its ``manifest.json`` lists has the size and SHA-256 recorded there
    (:func:`vsc_robot.outputs.verify_manifest`), the manifest lists the files the ``keep`` level needs
    (:func:`run_files`), metrics.json parses to a mapping and scenario.json equals ``s``; for a user's
    ``controller``, its ``controller.json`` also names the same spec and the same SHA-256 of the file
    (an edited controller runs again).
    """
    if controller:
        from vsc_robot.testbed import source_sha256

        try:
            prov = json.loads(outputs.read_own(run_dir / "controller.json"))
        except (OSError, ValueError, RecursionError):
            return None
        if (not isinstance(prov, dict) or prov.get("spec") != controller
                or prov.get("source_sha256") != source_sha256(controller)):
            return None
        if outputs.verify_manifest(run_dir, run_files(keep) + ("controller.json",)) is not None:
            return None
    elif os.path.lexists(run_dir / "controller.json") or outputs.verify_manifest(run_dir, run_files(keep)) is not None:
        return None  # (a user's controller's run is not the scenario's own composition's)
    try:  # vsc-robot's own files: never through a link (outputs.read_own)
        m = json.loads(outputs.read_own(run_dir / "metrics.json"))
        stored = json.loads(outputs.read_own(run_dir / "scenario.json"))
    except (OSError, ValueError, RecursionError):
        return None
    if not isinstance(m, dict) or stored != json.loads(json.dumps(s.to_dict())):
        return None
    return m
