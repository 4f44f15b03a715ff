"""One run end to end: scenario -> build -> simulate -> trajectory -> metrics / recording on disk.

Outputs go to ``OUT/<run-name>/``: ``metrics.json``, ``recording.rrd``,
``trajectory.npz`` and ``scenario.json`` (the resolved scenario). They are
written into a temporary directory that is renamed into place at the end, so a
directory named after a run is always complete.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vsc_robot import metrics as metrics_mod
from vsc_robot.build import Setup, build, measurement
from vsc_robot.errors import SimulationDiverged
from vsc_robot.scenario import Scenario
from vsc_robot.simulate import simulate
from vsc_robot.trajectory import Trajectory


@dataclass(frozen=True)
class RunResult:
    """What a run produced.

    Attributes:
        name: Run name (directory name).
        status: ``"ok"`` or ``"failed"``.
        reason: Failure reason (empty when ok).
        metrics: The metrics mapping (empty when failed).
        directory: Output directory, or None if nothing was written.
        wall_time_s: Wall-clock seconds spent simulating.
        n_steps: Control steps simulated.
    """

    name: str
    status: str
    reason: str = ""
    metrics: dict = field(default_factory=dict)
    directory: Path | None = None
    wall_time_s: float = 0.0
    n_steps: int = 0


def run_name(s: Scenario, overrides: dict | None = None) -> str:
    """Directory name of a run: the scenario name, plus ``key=value`` for each override."""
    if not overrides:
        return s.name
    parts = [f"{k.split('.')[-1]}={_fmt(v)}" for k, v in overrides.items()]
    return re.sub(r"[^A-Za-z0-9_.=,+\-]", "_", s.name + "__" + ",".join(parts))


def _fmt(v) -> str:
    if isinstance(v, (list, tuple)):
        return "_".join(_fmt(x) for x in v)
    return f"{v:g}" if isinstance(v, float) else str(v)


def simulate_setup(setup: Setup) -> Trajectory:
    """Resets the controller and runs the closed loop of a built scenario."""
    s = setup.scenario
    setup.controller.reset(setup.e_hat0)
    n_steps = int(np.floor(s.sim.duration / s.control_dt + 1e-9)) + 1
    return simulate(setup.plant, setup.controller, q0=setup.q0, qd0=setup.qd0, duration=s.sim.duration,
                    control_dt=s.control_dt, measure=measurement(s, setup.plant.n_joints, n_steps),
                    max_abs_velocity=s.sim.max_abs_velocity)


def simulate_scenario(s: Scenario) -> Trajectory:
    """Builds and simulates a scenario; returns the trajectory (nothing written)."""
    return simulate_setup(build(s))


def write_recording(path: Path, setup: Setup, traj: Trajectory, name: str) -> None:
    """The run's Rerun recording: all signals, the arm in 3D, the tool path desired vs actual."""
    from vsc_robot import recording

    # Kinematics only at the samples the 3D views can use (the recording decimates them anyway).
    idx = recording.decimated_indices(len(traj.t), recording.MAX_STRIP_POINTS)
    bodies = setup.plant.body_names()
    pos = setup.plant.body_positions(traj.q[idx], bodies)
    tool_d = setup.plant.body_positions(traj.theta_d[idx], ["payload"])[:, 0]
    recording.write_run_recording(path, traj, name=name, body_positions={b: pos[:, i] for i, b in enumerate(bodies)},
                                  design=setup.design, ee_path=(tool_d, pos[:, bodies.index("payload")]),
                                  body_index=idx)


def run(s: Scenario, out_root: str | Path, *, name: str | None = None, record: bool = True) -> RunResult:
    """Runs one scenario and writes its outputs.

    Args:
        s: The scenario.
        out_root: Parent directory; the run goes to ``out_root/<name>``.
        name: Directory name (default: the scenario's name).
        record: Write ``recording.rrd``.

    Returns:
        The result; a diverged simulation gives ``status="failed"`` with the reason, and its
        directory holds only ``failed.json`` and ``scenario.json``.
    """
    name = name or s.name
    setup = build(s)  # invalid input raises here, before anything is written
    out_root = Path(out_root)
    out_root.mkdir(parents=True, exist_ok=True)
    final = out_root / name
    tmp = out_root / f".{name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        (tmp / "scenario.json").write_text(json.dumps(s.to_dict(), indent=2))
        t0 = time.perf_counter()
        try:
            traj = simulate_setup(setup)
        except SimulationDiverged as exc:
            wall = time.perf_counter() - t0
            (tmp / "failed.json").write_text(json.dumps({"name": name, "status": "failed", "reason": str(exc)},
                                                        indent=2))
            _replace(tmp, final)
            return RunResult(name, "failed", str(exc), {}, final, wall, 0)
        wall = time.perf_counter() - t0
        m = metrics_mod.compute(traj, s)
        traj.save(tmp / "trajectory.npz")
        if record:
            write_recording(tmp / "recording.rrd", setup, traj, name)
        (tmp / "metrics.json").write_text(json.dumps(m, indent=2))
        _replace(tmp, final)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)  # only left over if something above raised
    return RunResult(name, "ok", "", m, final, wall, len(traj.t))


def _replace(tmp: Path, final: Path) -> None:
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
