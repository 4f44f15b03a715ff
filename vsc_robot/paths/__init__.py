"""Desired joint paths theta_d(t), theta_d'(t), theta_d''(t): pure functions of time.

Every path has ``__call__(t) -> (theta_d, theta_d', theta_d'')`` (scalar or array t), ``table(n_steps,
h)`` (the three at t_k = k h, shape (n_steps, 3, n): what the loop reads), ``n_joints``, ``t_span``
(the times a design samples it over) and ``peak_speed()``.

=============  ================================================================
kind           path
=============  ================================================================
``cosine``     theta_d = q0 + A (1 - cos(omega t)) (the thesis' family)
``quintic``    rest-to-rest quintic moves through waypoints (C^2)
``spline``     quintic interpolating spline through timed waypoints, at rest at both ends (C^2)
=============  ================================================================
"""

from __future__ import annotations

import numpy as np

from vsc_robot.paths.cosine import CosinePath
from vsc_robot.paths.quintic import QuinticPath
from vsc_robot.paths.spline import SplinePath, read_waypoints_csv

__all__ = ["CosinePath", "QuinticPath", "SplinePath", "check_dims", "check_spec", "from_spec"]


def from_spec(spec):
    """The path a scenario's ``[path]`` table describes (a validated :class:`vsc_robot.scenario.PathSpec`)."""
    if spec.kind == "cosine":
        return CosinePath.from_degrees(spec.q0_deg, spec.amplitude_deg, spec.omega)
    if spec.kind == "quintic":
        return QuinticPath(np.deg2rad(np.asarray(spec.waypoints_deg, float)), np.asarray(spec.durations, float))
    if spec.kind == "spline":
        if spec.file:
            times, w_deg = read_waypoints_csv(spec.file)
        else:
            times, w_deg = np.asarray(spec.times, float), np.asarray(spec.waypoints_deg, float)
        return SplinePath(times, np.deg2rad(w_deg))
    raise ValueError(f"path.kind {spec.kind!r} is not a path kind")


def check_spec(pa, check_field, read_file) -> None:
    """The checks of a ``[path]`` table that need no model, by its kind (before any path is built).

    Args:
        pa: The :class:`vsc_robot.scenario.PathSpec`.
        check_field: :func:`vsc_robot.scenario.check_field` (raises the one-line error naming the field).
        read_file: Reads ``pa.file`` as (times, waypoints_deg), raising the scenario's error.
    """
    if pa.kind == "cosine":
        check_field(pa.omega > 0, "path.omega", "> 0 rad/s", pa.omega)
        check_field(len(pa.q0_deg) == len(pa.amplitude_deg), "path.amplitude_deg",
                    f"a list of {len(pa.q0_deg)} values (one per joint, like path.q0_deg)", list(pa.amplitude_deg))
        return
    if pa.kind == "spline" and pa.file:
        times, w = read_file(pa)
    else:
        check_field(len(pa.waypoints_deg) >= 2, "path.waypoints_deg", "at least 2 rows of joint angles, deg",
                    [list(r) for r in pa.waypoints_deg])
        widths = {len(r) for r in pa.waypoints_deg}
        check_field(len(widths) == 1, "path.waypoints_deg", "rows of equal length (one angle per joint)",
                    [list(r) for r in pa.waypoints_deg])
        times, w = np.asarray(pa.times, float), np.asarray(pa.waypoints_deg, float)
    if pa.kind == "quintic":
        check_field(len(pa.durations) == len(w) - 1 and all(d > 0 for d in pa.durations), "path.durations",
                    f"{len(w) - 1} durations > 0 s (one per move between waypoints)", list(pa.durations))
    else:
        where = "path.file" if pa.file else "path.times"
        check_field(len(times) == len(w) and len(times) >= 2 and times[0] == 0 and bool(np.all(np.diff(times) > 0)),
                    where, f"{len(w)} strictly increasing times from 0 s (one per waypoint)",
                    f"{len(times)} times in the file's first column" if pa.file else list(times))  # not its content


def check_dims(pa, n_joints: int, check_field, read_file) -> dict:
    """Checks a ``[path]`` table against the model's joint count; returns its per-joint lists still to check
    (dotted name -> values), as :func:`vsc_robot.scenario.validate_dims` reads them."""
    if pa.kind == "cosine":
        return {"path.q0_deg": pa.q0_deg, "path.amplitude_deg": pa.amplitude_deg}
    if not pa.file:
        for j, row in enumerate(pa.waypoints_deg):
            check_field(len(row) == n_joints, f"path.waypoints_deg[{j}]", f"a list of {n_joints} angles (one per "
                        "joint), deg", list(row))
    else:
        _, w = read_file(pa)
        check_field(w.shape[1] == n_joints, "path.file", f"a table of t and {n_joints} joint angles per row",
                    pa.file)
    return {}
