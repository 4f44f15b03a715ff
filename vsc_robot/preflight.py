"""Checks a command runs before it simulates, so that a run that cannot be kept is not computed.

Each check writes nothing and raises a one-line error naming the flag or field:

* :func:`check_out_root` -- ``--out`` is, or can be created as, a writable directory;
* :func:`check_memory` -- the run's log fits in the memory available now;
* :func:`check_free_space` -- the output file system has room for the run's trajectory.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from vsc_robot.errors import OutputError, ScenarioError
from vsc_robot.outputs import _existing_ancestor

#: Float64 rows per joint and control step a run holds: its log (q, qd, q_meas, tau_cmd, tau and the
#: controller's signals: 11 for the thesis' law), the path's table at the control instants (3) and the
#: sensor's arrays, rounded up so that a few more signals do not make the estimate optimistic.
LOG_ROWS_PER_JOINT = 20
#: Most control steps a run may have before any count is made (far beyond what any memory holds).
MAX_STEPS = 1e13
#: Peak memory of a run over its log alone: the log, the trajectory's contiguous copies, the metrics'
#: temporaries.
PEAK_OVER_LOG = 2.5


def fmt_bytes(n: float) -> str:
    """``1.5 GiB``-style size."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PiB"


def log_bytes(n_steps: int, n_joints: int) -> int:
    """Bytes of one run's logged arrays (float64, :data:`LOG_ROWS_PER_JOINT` rows per joint and step)."""
    return int(n_steps) * LOG_ROWS_PER_JOINT * int(n_joints) * 8


def available_memory() -> int | None:
    """Bytes this process can still allocate: MemAvailable, capped by a cgroup (v2) limit; None if unknown."""
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError):
        return None
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        used = int(Path("/sys/fs/cgroup/memory.current").read_text())
        if limit != "max" and avail is not None:
            avail = min(avail, max(0, int(limit) - used))
    except (OSError, ValueError):
        pass
    return avail


def check_memory(duration: float, control_dt: float, n_joints: int, *, runs: int = 1) -> None:
    """Raises ScenarioError (``sim.duration``) if ``runs`` logs of this size would not fit in memory now.

    Args:
        duration: ``sim.duration``, s.
        control_dt: Control period, s.
        n_joints: Joints per run.
        runs: Runs held in memory at once (a lockstep batch, or a pool's concurrent batches).
    """
    from vsc_robot.simulate import n_control_steps

    ratio = duration / control_dt if control_dt > 0 else float("inf")
    if not ratio < MAX_STEPS:  # (not <: nan too) an integer step count would overflow, let alone the memory
        raise ScenarioError(f"sim.duration: {duration:g} s at a control period of {control_dt:g} s is more than "
                            f"{MAX_STEPS:.0e} control steps; shorten sim.duration")
    n_steps = n_control_steps(duration, control_dt)
    need = PEAK_OVER_LOG * log_bytes(n_steps, n_joints) * runs
    avail = available_memory()
    if avail is not None and need > avail:
        who = "its log needs" if runs == 1 else f"{runs} such runs at once need"
        raise ScenarioError(f"sim.duration: {duration:g} s at a control period of {control_dt:g} s is "
                            f"{n_steps:,} control steps; {who} about {fmt_bytes(need)} of memory and "
                            f"{fmt_bytes(avail)} is available; shorten sim.duration or raise controller.control_dt")


def check_out_root(root: str | Path, where: str = "--out") -> Path:
    """Raises OutputError unless ``root`` is a writable directory or can be created as one (creates nothing).

    Args:
        root: The output root.
        where: The flag or argument it came from, for the message.

    Returns:
        ``root`` as a Path.
    """
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise OutputError(f"{where} {root}: is a file, not a directory")
    base = _existing_ancestor(root)
    if not base.is_dir():
        raise OutputError(f"{where} {root}: {base} is a file, not a directory")
    if not os.access(base, os.W_OK | os.X_OK):
        why = "not writable"
        try:
            if os.statvfs(base).f_flag & os.ST_RDONLY:
                why = "on a read-only file system"
        except OSError:
            pass
        raise OutputError(f"{where} {root}: {base} is {why}; choose another --out")
    return root


def check_free_space(root: str | Path, need_bytes: int, what: str, where: str = "--out") -> None:
    """Raises OutputError if the file system of ``root`` has less than ``need_bytes`` free."""
    try:
        free = shutil.disk_usage(_existing_ancestor(Path(root))).free
    except OSError:
        return
    if need_bytes > free:
        raise OutputError(f"{where} {root}: {what} needs about {fmt_bytes(need_bytes)} on disk and "
                          f"{fmt_bytes(free)} is free")


def check_run(out_root: str | Path, name: str, duration: float, control_dt: float, n_joints: int, *,
              runs: int = 1, keep_trajectory: bool = True) -> None:
    """Everything that would stop writing a run, checked before simulating it: the output root, the run
    name and an existing run directory (:func:`vsc_robot.outputs.check_target`), memory, disk space (for the
    trajectory only when it is kept: ``keep_trajectory`` False, as a sweep keeping metrics, writes a few kB)."""
    from vsc_robot.outputs import check_target
    from vsc_robot.simulate import n_control_steps

    check_out_root(out_root, "output directory")
    check_target(out_root, name)
    check_memory(duration, control_dt, n_joints, runs=runs)
    if not keep_trajectory:
        return
    # The trajectory is about one log (uncompressed .npz); a recording adds roughly as much again, which
    # this lower bound leaves out rather than refuse a run that would fit.
    check_free_space(out_root, runs * log_bytes(n_control_steps(duration, control_dt), n_joints) // 2,
                     "the run's trajectory" if runs == 1 else f"{runs} runs' trajectories", "output directory")
