"""Measured transport delay fed back into a lockstep run, reproducibly.

A real-time run applies, at step k, the command of step j_k <= k (the newest that arrived by the
deadline t_k + h; :mod:`vsc_robot.node.client`). A lockstep run can apply the same rule from a
recorded or drawn delay sequence, so the effect of the transport on tracking is reproducible:

* :func:`lags_from_run` -- replay: j_k from a run's ``node_delay`` signal (a real-time run's record).
  Replaying a real-time run's delays in lockstep against the same controller reproduces that run
  bit for bit (tested): the plant, the sensor and the node compute the same numbers, only the clock
  differs.
* :func:`lags_from_histogram` -- draw: round trips r_j resampled from a run's ``node_rtt`` record (its
  empirical histogram; a lockstep run records every step's true round trip, a real-time run only a
  lower bound for a missed step) with a generator seeded by the scenario's seed; command j arrives at
  t_j + r_j and is applied from the first step k whose deadline t_k + h it meets
  (:func:`lags_from_round_trips`).

The lag of step k is k - j_k steps (j_k = -1, no command yet: zero torque, lag k + 1); the run logs it
as ``node_delay = lag h``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from vsc_robot.errors import InputError, ScenarioError

#: Added to the scenario's seed for the delay draw, so that it is its own stream (the sensor noise uses the seed).
SEED_STREAM = 0x4E4F4445  # "NODE"


def _signal(run_dir: str | Path, name: str, flag: str) -> tuple[np.ndarray, float]:
    from vsc_robot.trajectory import Trajectory, TrajectoryFormatError

    npz = Path(run_dir) / "trajectory.npz"
    if not npz.is_file():
        raise ScenarioError(f"{flag} {run_dir}: no trajectory.npz there (give a node run's directory, e.g. "
                            "runs/oh1994_two_link__control_dt=0.001,node=realtime-...)")
    try:
        traj = Trajectory.load(npz)
    except (TrajectoryFormatError, OSError, ValueError) as exc:
        raise InputError(f"{flag} {run_dir}: trajectory.npz unreadable ({type(exc).__name__}: {exc})") from None
    if name not in traj.signals:
        raise ScenarioError(f"{flag} {run_dir}: the run has no {name} signal (not a run against a node)")
    h = float(traj.t[1] - traj.t[0]) if len(traj.t) > 1 else 0.0
    return np.asarray(traj.signals[name][:, 0], float), h


def lags_from_run(run_dir: str | Path, control_dt: float, n_steps: int) -> np.ndarray:
    """Per-step lags (steps, int64, shape (n_steps,)) replayed from a run's ``node_delay`` signal.

    Raises:
        ScenarioError: no such run, no node_delay signal, another control period or step count.
    """
    delay, h = _signal(run_dir, "node_delay", "--replay-delays")
    if len(delay) != n_steps or not math.isclose(h, control_dt, rel_tol=1e-9):
        raise ScenarioError(f"--replay-delays {run_dir}: that run has {len(delay)} steps of {h:g} s, this one "
                            f"{n_steps} of {control_dt:g} s (replay a run of the same scenario)")
    lags = np.rint(delay / control_dt).astype(np.int64)
    j = np.arange(n_steps) - lags
    if (lags < 0).any() or (j < -1).any() or (np.diff(j) < 0).any():
        raise ScenarioError(f"--replay-delays {run_dir}: node_delay is not a delay sequence (negative, or the "
                            "applied step goes backwards)")
    return lags


def lags_from_round_trips(rtt_s: np.ndarray, control_dt: float) -> np.ndarray:
    """Lags (steps) when command j arrives r_j after t_j and applies from the first deadline t_k + h it meets.

    Step k applies the newest j <= k with r_j <= (k - j + 1) h; none yet: lag k + 1 (zero torque).

    Args:
        rtt_s: Round trip of every step's command, shape (n_steps,), s.
        control_dt: Control period h, s.
    """
    n = len(rtt_s)
    first = np.arange(n) + np.maximum(np.ceil(np.asarray(rtt_s) / control_dt - 1e-12).astype(np.int64) - 1, 0)
    best = np.full(n, -1, np.int64)
    ok = first < n
    np.maximum.at(best, first[ok], np.arange(n)[ok])
    j = np.maximum.accumulate(best)
    return np.arange(n) - j


def lags_from_histogram(run_dir: str | Path, control_dt: float, n_steps: int, seed: int) -> np.ndarray:
    """Lags drawn from the round trips a run recorded (``node_rtt``), resampled with the scenario's seed."""
    rtt, _ = _signal(run_dir, "node_rtt", "--delay-histogram")
    rtt = rtt[np.isfinite(rtt) & (rtt > 0)]
    if rtt.size == 0:
        raise ScenarioError(f"--delay-histogram {run_dir}: its node_rtt holds no positive round trip")
    rng = np.random.default_rng([int(seed), SEED_STREAM])
    return lags_from_round_trips(rng.choice(rtt, size=n_steps, replace=True), control_dt)
