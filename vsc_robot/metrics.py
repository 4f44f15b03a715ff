"""Trajectory -> metrics (what ``metrics.json`` holds). Pure functions; per-joint lists, SI units."""

from __future__ import annotations

import math

import numpy as np

from vsc_robot.scenario import Scenario
from vsc_robot.trajectory import Trajectory

#: Per-joint metric keys (each a list of n floats), in report order.
PER_JOINT = ("ultimate_tracking_error", "tracking_error_max", "tracking_error_max_time", "tracking_error_rms", "peak_velocity", "peak_velocity_estimate", "peak_torque",
             "torque_total_variation_per_s", "peak_estimation_error_velocity_late", "torque_hf_rms")

#: The chattering measure's smoothing window, s: torque_hf_rms is the RMS over the metric window of tau minus
#: its centred moving mean over this span (a boxcar whose first null is at 1 / span = 100 Hz; the path's and
#: the closed loop's content, < 5 Hz, passes it unchanged to < 1 %), i.e. the torque's content above ~50 Hz.
TORQUE_HF_SPAN = 0.01


def _col_max(a: np.ndarray) -> np.ndarray:
    """``a.max(axis=0)`` of a (T, n) signal, one column at a time: the same values (a maximum does not depend
    on the order), ~10x faster than numpy's axis-0 reduction over n = 2-7 columns (its inner loop is n long)."""
    return np.array([a[:, j].max() for j in range(a.shape[1])]) if a.shape[0] else a.max(axis=0)


def _col_argmax(a: np.ndarray) -> np.ndarray:
    """``np.argmax(a, axis=0)`` one column at a time (the same first maxima), as :func:`_col_max`."""
    return np.array([int(np.argmax(a[:, j])) for j in range(a.shape[1])], dtype=np.intp)


def _rows_any(mask_of_column, n: int) -> np.ndarray:
    """``np.any(m, axis=1)`` of the (T, n) mask whose column j is ``mask_of_column(j)``, one column at a time."""
    out = mask_of_column(0).copy()
    for j in range(1, n):
        out |= mask_of_column(j)
    return out


def reaching_time(t: np.ndarray, sigma: np.ndarray, threshold: float) -> float | None:
    """First time after which every |sigma_i| stays below ``threshold``.

    Args:
        t: Times, shape (T,), s.
        sigma: Sliding variables, shape (T, n).
        threshold: Bound on |sigma_i|.

    Returns:
        The time in s, or None if the last sample is already outside.
    """
    outside = _rows_any(lambda j: np.abs(sigma[:, j]) >= threshold, sigma.shape[1])
    if outside[-1]:
        return None
    idx = np.flatnonzero(outside)
    return float(t[0]) if idx.size == 0 else float(t[idx[-1] + 1])


#: Reaching allowance of the ultimate-window rule when the run never reaches its surface, s (the
#: sliding-mode laws reach it from the region of interest in ~c_s / (rho + beta), < 0.15 s on the thesis' arm).
REACHING_ALLOWANCE = 0.25
#: The ultimate window starts once the initial error's transient bound has decayed below this fraction.
TRANSIENT_FRACTION = 0.02
#: A metric window shorter than this says little: the run warns.
MIN_WINDOW = 0.25


def error_time_constant(s: Scenario, law: str | None) -> float | None:
    """The slowest time constant of the law's nominal error dynamics, s (None for a user's controller).

    The law's part states it (its module's ``error_time_constant``): for the sliding-mode laws on
    sigma = m e1 + e2 = 0, e1' = -m e1, so 1 / min m; for the linear laws the slowest pole of
    e1'' + 2 zeta w e1' + w^2 e1 = 0. None for a user's controller (``law`` None) or a law that states none.
    """
    mod = _law(law)
    rule = getattr(mod, "error_time_constant", None) if mod is not None else None
    return rule(s) if rule is not None else None


def _law(law: str | None):
    """The module of a registered law, else None (a user's controller)."""
    from vsc_robot.laws import MODULES

    return MODULES.get(law) if law is not None else None


def _estimator(kind: str | None):
    from vsc_robot.estimators import MODULES

    return MODULES.get(kind) if kind is not None else None


def _settling_time(tau: float, repeated: bool, fraction: float) -> float:
    """The time after which the transient bound e^(-t/tau) (or (1 + t/tau) e^(-t/tau) for a repeated pole) < fraction."""
    if not repeated:
        return tau * math.log(1.0 / fraction)
    x = math.log(1.0 / fraction)
    for _ in range(50):  # (1 + x) e^-x = f  <=>  x = ln(1 + x) - ln f (a contraction for x > 0)
        x = math.log(1.0 + x) + math.log(1.0 / fraction)
    return tau * x


def ultimate_start(s: Scenario, law: str | None, reaching: float | None = None) -> tuple[float, str]:
    """t_u of the ultimate window [t_u, T] and how it was chosen.

    The scenario's ``sim.ultimate_start`` if set; else the rule: t_u = t_r + t_2%, where t_r is the
    measured reaching time of the sliding-mode laws (:func:`reaching_time` on the true sigma), at most
    the 0.25 s allowance (a later one, or none, means sigma's band exceeds ``sim.sigma_threshold``;
    0 for the linear laws) and t_2% the time the law's error dynamics take
    to shrink an initial error to 2 % (ln 50 tau_c, tau_c from :func:`error_time_constant`). From t_u
    on, what remains is the ultimate error the theorems bound, not the initial transient. A controller
    without a known law: the last half of the run.
    """
    if s.sim.ultimate_start:
        return float(s.sim.ultimate_start), "sim.ultimate_start"
    tau = error_time_constant(s, law)
    if tau is None:
        return s.sim.duration / 2, "last half of the run (no error time constant known for this controller)"
    mod = _law(law)
    sliding = bool(getattr(mod, "SLIDING", False))
    # A measured reaching time beyond the allowance means the sigma threshold is below this run's sliding
    # band (e.g. a slow observer's), not a slow reaching: the design reaches from Omega_r within the allowance.
    t_r = min(REACHING_ALLOWANCE, REACHING_ALLOWANCE if reaching is None else reaching) if sliding else 0.0
    repeated = not sliding and bool(getattr(mod, "repeated_pole", lambda s: False)(s))
    t_settle = _settling_time(tau, repeated, TRANSIENT_FRACTION)
    return t_r + t_settle, (f"rule: reaching {t_r:.3g} s + {TRANSIENT_FRACTION:.0%} settling {t_settle:.3g} s "
                            f"(error time constant {tau:.3g} s)")


def torque_hf_rms(t: np.ndarray, tau: np.ndarray, window: tuple[float, float], span: float = TORQUE_HF_SPAN
                  ) -> np.ndarray:
    """RMS over ``window`` of tau minus its centred moving mean over ``span`` s, shape (n,), N m.

    A chattering measure that, unlike the total variation, does not grow with the sampling rate for the
    same torque signal: the high-frequency torque's RMS (what heats a motor and excites a structure).
    """
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    half = max(1, int(round(span / dt / 2)))
    c = np.concatenate([np.zeros((1, tau.shape[1])), np.cumsum(tau, axis=0)])
    idx = np.arange(len(t))
    lo, hi = np.clip(idx - half, 0, len(t)), np.clip(idx + half + 1, 0, len(t))
    mean = (c[hi] - c[lo]) / (hi - lo)[:, None]
    w = (t >= window[0] - 1e-12) & (t <= window[1] + 1e-12)
    hf = (tau - mean)[w]
    return np.sqrt((hf ** 2).mean(axis=0)) if hf.size else np.full(tau.shape[1], np.nan)


def true_sigma(traj: Trajectory, surface_slope) -> np.ndarray:
    """sigma_i = m_i e1_i + e2_i on the true state, shape (T, n), rad/s."""
    return np.asarray(surface_slope, float) * traj.e1 + traj.e2


def compute(traj: Trajectory, s: Scenario) -> dict:
    """The run's metrics, from the signals the run has (by name).

    Every run gets the tracking, velocity and torque metrics; ``peak_velocity_estimate`` and
    ``peak_estimation_error_velocity_late`` need a velocity estimate; the saturation fractions need
    ``sat_a``/``sat_b`` (the oh1994 law) and ``reaching_time_estimate`` needs ``sigma_hat``.
    Metrics a run cannot have are ``null``.

    Args:
        traj: The closed-loop trajectory.
        s: Its scenario (window, thresholds, identification fields).

    Returns:
        A JSON-serialisable mapping; per-joint values are lists.
    """
    a, b = s.window
    w = (traj.t >= a - 1e-12) & (traj.t <= b + 1e-12)
    e1_all = traj.e1  # computed once: the property allocates
    e1 = np.abs(e1_all[w])
    law = traj.info.get("law")
    t_end = float(traj.t[-1])
    reach = reaching_time(traj.t, true_sigma(traj, s.controller.surface_slope), s.sim.sigma_threshold)
    t_u, how = ultimate_start(s, law, reach)
    warnings = []
    ult = None
    if t_end - t_u < MIN_WINDOW - 1e-12:
        warnings.append(f"ultimate window [{t_u:.3g}, {t_end:g}] s is shorter than {MIN_WINDOW:g} s ({how}): "
                        f"ultimate_tracking_error needs sim.duration >= {t_u + MIN_WINDOW:.3g} s")
    else:
        ult = _col_max(np.abs(e1_all[traj.t >= t_u - 1e-12])).tolist()
    if b - a < MIN_WINDOW - 1e-12:
        warnings.append(f"sim.window [{a:g}, {b:g}] s is shorter than {MIN_WINDOW:g} s: tracking_error_max says little")
    elif a < t_u - 1e-12 and t_end - t_u >= MIN_WINDOW:
        warnings.append(f"sim.window [{a:g}, {b:g}] s starts before the transient has decayed (t_u = {t_u:.3g} s): "
                        "tracking_error_max measures the transient; ultimate_tracking_error is the ultimate error")
    duration = float(traj.t[-1] - traj.t[0]) or 1.0
    dtau = np.abs(np.diff(traj.tau, axis=0)).sum(axis=0) / duration
    est_kind = traj.info.get("estimator")
    law = traj.info.get("law")
    est_mod, law_mod = _estimator(est_kind), _law(law)
    est_fields = getattr(est_mod, "metrics_fields", lambda s: {})(s)
    law_fields = getattr(law_mod, "metrics_fields", lambda s: {})(s)
    sat = traj.signals.get("sat_a"), traj.signals.get("sat_b")
    sat_any = (sat[0] > 0.5) | (sat[1] > 0.5) if sat[0] is not None and sat[1] is not None else None
    if traj.qd_hat is not None:
        # "Late": after an observer's peaking has decayed (its part's peaking_time, 10 eps ln(1/eps) for the
        # high-gain observer); an estimator that does not peak: the whole run.
        peaking = getattr(est_mod, "peaking_time", None)
        late = (traj.t >= peaking(s)) if peaking is not None else np.ones_like(traj.t, bool)
        err = (np.abs(traj.signals["e2_hat"] - traj.e2) if "e2_hat" in traj.signals
               else np.abs(traj.qd_hat - traj.qd))
        est_err = _col_max(err[late] if late.any() else err).tolist()
        peak_est = _col_max(np.abs(traj.qd_hat)).tolist()
    else:
        est_err = peak_est = None
    out = {
        "name": s.name,
        "seed": s.seed,
        "controller": traj.info.get("controller"),
        "estimator": est_kind,
        "law": law,
        "reads_true_state": bool(traj.info.get("reads_true_state", False)),
        "path": s.path.kind,
        "eps": est_fields.get("eps"),
        "mu": law_fields.get("mu"),
        "switching": law_fields.get("switching"),
        "payload": s.plant.payload,
        "nominal_payload": s.nominal.payload,
        "duration": s.sim.duration,
        "control_dt": s.control_dt,
        "window": [a, b],
        "ultimate_window": [t_u, t_end],
        "ultimate_window_rule": how,
        "n_joints": traj.n_joints,
        "ultimate_tracking_error": ult,
        "tracking_error_max": _col_max(e1).tolist(),
        "tracking_error_rms": np.sqrt((e1 ** 2).mean(axis=0)).tolist(),
        "tracking_error_max_time": traj.t[w][_col_argmax(e1)].tolist() if e1.size else None,
        "peak_velocity": _col_max(np.abs(traj.qd)).tolist(),
        "peak_velocity_estimate": peak_est,
        "peak_torque": _col_max(np.abs(traj.tau)).tolist(),
        "torque_total_variation_per_s": dtau.tolist(),
        "torque_hf_rms": torque_hf_rms(traj.t, traj.tau, (a, b)).tolist(),
        "peak_estimation_error_velocity_late": est_err,
        "saturated_fraction": float(sat_any.any(axis=1).mean()) if sat_any is not None else None,
        "saturated_fraction_per_joint": sat_any.mean(axis=0).tolist() if sat_any is not None else None,
        "last_saturation_time": (float(traj.t[np.flatnonzero(sat_any.any(axis=1))[-1]])
                                 if sat_any is not None and sat_any.any() else None),
        "torque_limited_fraction": (float(_rows_any(lambda j: np.abs(traj.tau[:, j]) >= np.broadcast_to(
            np.asarray(s.plant.torque_limit, float), (traj.n_joints,))[j] * (1 - 1e-12), traj.n_joints).mean())
                                    if s.plant.torque_limit else 0.0),
        "reaching_time": reach,
        "reaching_time_estimate": (reaching_time(traj.t, traj.signals["sigma_hat"], s.sim.sigma_threshold)
                                   if "sigma_hat" in traj.signals else None),
        "final_tracking_error": np.abs(e1_all[-1]).tolist(),
        "warnings": warnings,
    }
    return out


def flatten(metrics: dict) -> dict:
    """One level: per-joint lists become ``key_1``, ``key_2``, ... (for tables)."""
    flat = {}
    for k, v in metrics.items():
        if k == "warnings":
            flat[k] = "; ".join(v)
        elif k == "ultimate_window":
            flat["ultimate_window_start"], flat["ultimate_window_end"] = v
        elif isinstance(v, list) and k != "window":
            for i, x in enumerate(v):
                flat[f"{k}_{i + 1}"] = x
        elif k == "window":
            flat["window_start"], flat["window_end"] = v
        else:
            flat[k] = v
    return flat
