"""Chapter 3: output-feedback tracking for input-output models with zero dynamics.

The thesis' class (3.1) is y^(n) = f(.) + g(.) u^(m), m < n, with f, g depending on
y..y^(n-1), u..u^(m-1) and a bounded disturbance d(t). With m integrators augmented at the
input (z_1 = u, ..., z_m = u^(m-1), v = u^(m) the new input) z is known, and only the output
derivatives are estimated, by the observer (3.13)-(3.14) on the tracking error e = y - y_r:

    e1_hat' = e2_hat + (alpha1/eps)(e1 - e1_hat)
    e2_hat' = (alpha2/eps^2)(e1 - e1_hat) + f0(e_hat + y_r, z) + g0(e_hat + y_r, z) v - y_r''   (n = 2)

and the law (3.33), sigma = m1 e1_hat + e2_hat:

    psi1 = g0^-1 [-M (A e_hat + B f0) + y_r^(n)] = (y_r'' - m1 e2_hat - f0) / g0
    psi2 = -g0^-1 (rho + mu1)
    v    = S1 sat(psi1 / S1) + S2 sat(psi2 / S2) sgn(sigma),

S1, S2 the maxima of |psi1|, |psi2| over the region of interest E_r x Y_R x Omega_z, and mu1 from
(3.30): mu1 >= (k k_r k_s + 2 mu2) / (1 - k k_r), k >= |g/g0 - 1| (3.10), k_s (3.31).

The thesis gives no example; this module supplies one (docs/ch3_example.md says why it satisfies
Assumptions 3.1-3.6): a link driven through a viscoelastic (series-elastic) coupling by an
actuator whose angle u is the plant input,

    J y'' = k (u - y) + k3 (u - y)^3 + c (u' - y') - b y' - mgl sin y + d(t),

i.e. y'' = f(y, y', u, d) + g u' with g = c / J: n = 2, m = 1, one augmented integrator
(v = u', the actuator's velocity command). Its zero dynamics (y = 0) are
c u' = -(k u + k3 u^3 + d): minimum phase. The normal-form zero-dynamics state is
eta = u - (J/c) y'. The controller's nominal model has other J, k, c, b, mgl and no cubic
stiffness; d(t) is unknown to it.

The plant is simulated in numpy (RK4, v held over the control period, so u is exact); all eps of a
scenario run in one vectorized loop. The observer is :func:`vsc_robot.observer.discretize` (exact
FOH/ZOH), which is (3.13)-(3.14) for n = 2 with drift d = f0 + g0 v - y_r''.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vsc_robot.errors import DesignError, SimulationDiverged
from vsc_robot.observer import discretize
from vsc_robot.scenario import SCENARIO_DIR, load_raw
from vsc_robot.typed_toml import apply_overrides, build_dataclass, check_field, parse_value

DEFAULT_CH3_SCENARIO = SCENARIO_DIR / "ch3_sea_tracking.toml"
#: Units of :func:`ch3_metrics`' per-eps keys (u is the actuator angle, v = u' its rate).
METRIC_UNITS = {"ultimate_abs_e1": "rad", "ultimate_rms_e1": "rad", "peak_abs_e1": "rad", "peak_abs_y": "rad",
                "peak_abs_y_dot": "rad/s", "peak_abs_u": "rad", "peak_abs_v": "rad/s", "peak_abs_e2_hat": "rad/s",
                "peak_abs_eta": "rad", "ultimate_abs_eta": "rad"}
#: Subdirectory of a run directory the PNGs go to (as ``vsc-robot report`` does).
PARAMS = ("inertia", "stiffness", "stiffness_cubic", "coupling_damping", "link_damping", "gravity_torque")

Pair = tuple[float, ...]


# --------------------------------------------------------------------------- scenario schema


@dataclass(frozen=True)
class LinkParams:
    """Physical parameters of the link and its coupling.

    Attributes:
        inertia: J, kg m^2 (> 0).
        stiffness: k, N m/rad (>= 0; 0 only with k3 > 0).
        stiffness_cubic: k3, N m/rad^3 (>= 0; hardening).
        coupling_damping: c, N m s/rad (> 0; makes g = c/J nonzero).
        link_damping: b, N m s/rad (>= 0).
        gravity_torque: m g l, N m (>= 0).
    """

    inertia: float = 0.11
    stiffness: float = 4.4
    stiffness_cubic: float = 0.5
    coupling_damping: float = 0.45
    link_damping: float = 0.06
    gravity_torque: float = 0.55


@dataclass(frozen=True)
class UncertaintySpec:
    """The box the true parameters are known to lie in (the design covers all of it).

    Attributes:
        inertia: [min, max] of J.
        stiffness: [min, max] of k.
        stiffness_cubic: [min, max] of k3.
        coupling_damping: [min, max] of c.
        link_damping: [min, max] of b.
        gravity_torque: [min, max] of m g l.
        disturbance_max: Bound on |d(t)|, N m (>= 0).
    """

    inertia: Pair = (0.09, 0.12)
    stiffness: Pair = (3.5, 4.5)
    stiffness_cubic: Pair = (0.0, 0.6)
    coupling_damping: Pair = (0.42, 0.55)
    link_damping: Pair = (0.0, 0.08)
    gravity_torque: Pair = (0.4, 0.6)
    disturbance_max: float = 0.3


@dataclass(frozen=True)
class DisturbanceSpec:
    """d(t) = sum_i amplitude_i sin(omega_i t + phase_i), N m (unknown to the controller).

    Attributes:
        amplitude: Amplitudes, N m.
        omega: Angular frequencies, rad/s.
        phase: Phases, rad.
    """

    amplitude: Pair = (0.15, 0.1)
    omega: Pair = (2.3, 5.1)
    phase: Pair = (0.0, 1.0)


@dataclass(frozen=True)
class ReferenceSpec:
    """y_r(t) = sum_i amplitude_i (1 - cos(omega_i t)), rad: smooth, bounded, starts at rest.

    Attributes:
        amplitude: Amplitudes, rad.
        omega: Angular frequencies, rad/s (> 0).
    """

    amplitude: Pair = (0.4, 0.15)
    omega: Pair = (1.0, 2.5)


@dataclass(frozen=True)
class Ch3ControllerSpec:
    """Observer, surface, region of interest and law.

    Attributes:
        alpha1: Observer gain alpha1 (> 0).
        alpha2: Observer gain alpha2 (> 0, real roots: alpha1^2 >= 4 alpha2).
        surface_slope: m1 of sigma = m1 e1_hat + e2_hat, 1/s (> 0).
        region_cs: E_r bound on |sigma| (> 0).
        region_cz: E_r bound on |e1| (> 0).
        projection_cs: E_s bound on |sigma| where f0 and rho are evaluated (>= region_cs).
        z_range: Omega_z = {z_min <= u <= z_max}, rad (the actuator angles the design covers).
        reach_margin: mu2 of (3.30) (>= 0).
        design_margin: Relative margin on the sampled maxima (>= 0).
        design_samples: Samples per axis of the design grid (>= 5).
        s1: S1; 0 = computed.
        s2: S2; 0 = computed.
        mu1: mu1; 0 = computed from (3.30).
        switching: ``"sgn"`` or ``"sat"`` (sat(sigma/mu)).
        mu: Boundary-layer width (> 0).
        control_dt: Control period, s (> 0).
    """

    alpha1: float = 2.0
    alpha2: float = 1.0
    surface_slope: float = 2.0
    region_cs: float = 1.0
    region_cz: float = 0.3
    projection_cs: float = 1.2
    z_range: Pair = (-0.6, 1.6)
    reach_margin: float = 0.5
    design_margin: float = 0.05
    design_samples: int = 17
    s1: float = 0.0
    s2: float = 0.0
    mu1: float = 0.0
    switching: str = "sgn"
    mu: float = 0.05
    control_dt: float = 1e-4


@dataclass(frozen=True)
class Ch3InitialSpec:
    """Initial conditions.

    Attributes:
        e0: Tracking error (e1, e2) at t = 0, rad and rad/s.
        e_hat0: Observer estimate at t = 0.
        z0: Actuator angle u(0), rad (the augmented integrator's state).
    """

    e0: Pair = (0.2, 0.0)
    e_hat0: Pair = (0.0, 0.0)
    z0: float = 0.0


@dataclass(frozen=True)
class Ch3SimSpec:
    """Horizon and metrics.

    Attributes:
        duration: T, s (> 0).
        window: Ultimate window [a, b] for the tracking error, s (b = 0 means T).
        plant_substeps: RK4 steps per control period (>= 1).
        max_abs_state: Divergence guard on |y|, |y'|, |u|.
    """

    duration: float = 12.0
    window: Pair = (6.0, 0.0)
    plant_substeps: int = 1
    max_abs_state: float = 1e3


@dataclass(frozen=True)
class Ch3Scenario:
    """A Chapter 3 tracking scenario (all eps run together).

    Attributes:
        name: Run name (letters, digits, ``-_.=,+``).
        seed: Seed (the example draws nothing at random; kept for the house rule).
        description: Free text.
        kind: Scenario family, ``"ch3_tracking"`` (lets a dispatcher tell it from an arm scenario).
        eps: Observer parameters, s (each > 0).
    """

    name: str = "ch3_sea_tracking"
    seed: int = 0
    description: str = ""
    kind: str = "ch3_tracking"
    eps: tuple[float, ...] = (0.02, 0.01, 0.005, 0.0025)
    plant: LinkParams = field(default_factory=LinkParams)
    nominal: LinkParams = field(default_factory=lambda: LinkParams(0.1, 4.0, 0.0, 0.5, 0.0, 0.5))
    uncertainty: UncertaintySpec = field(default_factory=UncertaintySpec)
    disturbance: DisturbanceSpec = field(default_factory=DisturbanceSpec)
    reference: ReferenceSpec = field(default_factory=ReferenceSpec)
    controller: Ch3ControllerSpec = field(default_factory=Ch3ControllerSpec)
    initial: Ch3InitialSpec = field(default_factory=Ch3InitialSpec)
    sim: Ch3SimSpec = field(default_factory=Ch3SimSpec)

    @property
    def window(self) -> tuple[float, float]:
        """Ultimate window (a, b), s."""
        a, b = self.sim.window
        return float(a), float(b or self.sim.duration)

    def to_dict(self) -> dict[str, Any]:
        """Plain mapping (lists for tuples)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))


def validate_ch3(s: Ch3Scenario) -> Ch3Scenario:
    """Range checks; raises ScenarioError naming the field."""
    import re

    check_field(bool(re.fullmatch(r"[A-Za-z0-9_.=,+\-]+", s.name)), "name", "letters, digits and _.=,+- only", s.name)
    check_field(s.seed >= 0, "seed", ">= 0", s.seed)
    check_field(s.kind == "ch3_tracking", "kind", "'ch3_tracking'", s.kind)
    check_field(len(s.eps) >= 1 and all(e > 0 for e in s.eps), "eps", "a non-empty list of values > 0 s", list(s.eps))
    u = s.uncertainty
    for sec in ("plant", "nominal"):
        p = getattr(s, sec)
        for name in PARAMS:
            v = getattr(p, name)
            positive = name in ("inertia", "coupling_damping")
            check_field(v > 0 if positive else v >= 0, f"{sec}.{name}", "> 0" if positive else ">= 0", v)
        # k = 0 with k3 > 0 (purely hardening coupling) leaves the zero dynamics c u' = -k3 u^3 asymptotically
        # but not exponentially stable, which Assumption 3.3 allows; k = k3 = 0 has no restoring force at all.
        check_field(p.stiffness > 0 or p.stiffness_cubic > 0, f"{sec}.stiffness_cubic",
                    f"> 0 when {sec}.stiffness = 0 (minimum phase)", p.stiffness_cubic)
    for name in PARAMS:
        box = getattr(u, name)
        check_field(len(box) == 2 and box[0] <= box[1], f"uncertainty.{name}", "[min, max] with min <= max", list(box))
        v = getattr(s.plant, name)
        check_field(box[0] <= v <= box[1], f"plant.{name}", f"in uncertainty.{name} = [{box[0]:g}, {box[1]:g}]", v)
    check_field(u.inertia[0] > 0 and u.coupling_damping[0] > 0, "uncertainty.inertia",
           "> 0 (and uncertainty.coupling_damping > 0) at the lower end", list(u.inertia))
    check_field(u.disturbance_max >= 0, "uncertainty.disturbance_max", ">= 0 N m", u.disturbance_max)
    d = s.disturbance
    check_field(len(d.amplitude) == len(d.omega) == len(d.phase), "disturbance.omega",
           "as many values as disturbance.amplitude and disturbance.phase", list(d.omega))
    check_field(sum(abs(a) for a in d.amplitude) <= u.disturbance_max + 1e-12, "disturbance.amplitude",
           f"of total size <= uncertainty.disturbance_max = {u.disturbance_max:g}", list(d.amplitude))
    r = s.reference
    check_field(len(r.amplitude) == len(r.omega) and len(r.omega) >= 1, "reference.omega",
           "as many values as reference.amplitude (>= 1)", list(r.omega))
    check_field(all(w > 0 for w in r.omega), "reference.omega", "> 0 rad/s", list(r.omega))
    c = s.controller
    check_field(c.alpha1 > 0, "controller.alpha1", "> 0", c.alpha1)
    check_field(c.alpha2 > 0, "controller.alpha2", "> 0", c.alpha2)
    check_field(c.alpha1 ** 2 >= 4 * c.alpha2, "controller.alpha2", f"<= alpha1^2/4 = {c.alpha1 ** 2 / 4:g} (real roots)",
           c.alpha2)
    check_field(c.surface_slope > 0, "controller.surface_slope", "> 0", c.surface_slope)
    check_field(c.region_cs > 0, "controller.region_cs", "> 0", c.region_cs)
    check_field(c.region_cz > 0, "controller.region_cz", "> 0", c.region_cz)
    check_field(c.projection_cs >= c.region_cs, "controller.projection_cs", f">= controller.region_cs = {c.region_cs:g}",
           c.projection_cs)
    check_field(len(c.z_range) == 2 and c.z_range[0] < c.z_range[1], "controller.z_range", "[z_min, z_max] with z_min < z_max",
           list(c.z_range))
    check_field(c.z_range[0] <= s.initial.z0 <= c.z_range[1], "initial.z0", f"in controller.z_range = {list(c.z_range)}",
           s.initial.z0)
    check_field(c.reach_margin >= 0, "controller.reach_margin", ">= 0", c.reach_margin)
    check_field(c.design_margin >= 0, "controller.design_margin", ">= 0", c.design_margin)
    check_field(c.design_samples >= 5, "controller.design_samples", ">= 5", c.design_samples)
    for name in ("s1", "s2", "mu1"):
        check_field(getattr(c, name) >= 0, f"controller.{name}", ">= 0 (0 = computed)", getattr(c, name))
    check_field(c.switching in ("sgn", "sat"), "controller.switching", "'sgn' or 'sat'", c.switching)
    check_field(c.mu > 0, "controller.mu", "> 0", c.mu)
    check_field(0 < c.control_dt <= 0.01, "controller.control_dt", "in (0, 0.01] s", c.control_dt)
    i = s.initial
    check_field(len(i.e0) == 2, "initial.e0", "two values (e1, e2)", list(i.e0))
    check_field(len(i.e_hat0) == 2, "initial.e_hat0", "two values (e1_hat, e2_hat)", list(i.e_hat0))
    si = s.sim
    check_field(si.duration > 0, "sim.duration", "> 0 s", si.duration)
    check_field(si.plant_substeps >= 1, "sim.plant_substeps", ">= 1", si.plant_substeps)
    check_field(si.max_abs_state > 0, "sim.max_abs_state", "> 0", si.max_abs_state)
    check_field(len(si.window) == 2, "sim.window", "two numbers [a, b] (b = 0 means the duration)", list(si.window))
    a, b = s.window
    check_field(0 <= a < b <= si.duration + 1e-12, "sim.window",
                f"0 <= a < b <= sim.duration = {si.duration:g} s (a shorter duration needs its own window: "
                "--window A,B or --set sim.window=[A,B])", list(si.window))
    return s


def load_ch3(path: str | Path = DEFAULT_CH3_SCENARIO, overrides: dict[str, Any] | None = None) -> Ch3Scenario:
    """Loads, overrides (dotted names) and validates a Chapter 3 scenario."""
    raw = load_raw(path)
    ov = {k: (parse_value(v) if isinstance(v, str) else v) for k, v in (overrides or {}).items()}
    return validate_ch3(build_dataclass(Ch3Scenario, apply_overrides(raw, ov, Ch3Scenario), ""))


def _as_scenario(path_or_scenario, overrides) -> Ch3Scenario:
    if isinstance(path_or_scenario, Ch3Scenario):
        if overrides:
            raw = apply_overrides(path_or_scenario.to_dict(), overrides, Ch3Scenario)
            return validate_ch3(build_dataclass(Ch3Scenario, raw, ""))
        return validate_ch3(path_or_scenario)
    return load_ch3(path_or_scenario if path_or_scenario is not None else DEFAULT_CH3_SCENARIO, overrides)


# --------------------------------------------------------------------------- model, reference, disturbance


def drift(p: LinkParams, y, yd, u, d=0.0):
    """f(y, y', u, d) of y'' = f + g u' (rad/s^2), any broadcastable shapes."""
    defl = u - y
    return (p.stiffness * defl + p.stiffness_cubic * defl ** 3 - (p.coupling_damping + p.link_damping) * yd
            - p.gravity_torque * np.sin(y) + d) / p.inertia


def input_gain(p: LinkParams) -> float:
    """g = c / J of y'' = f + g u' (1/s)."""
    return p.coupling_damping / p.inertia


def reference(s: Ch3Scenario, t):
    """y_r, y_r', y_r'' at time(s) t (rad, rad/s, rad/s^2)."""
    t = np.asarray(t, float)[..., None]
    a, w = np.asarray(s.reference.amplitude), np.asarray(s.reference.omega)
    c, sn = np.cos(w * t), np.sin(w * t)
    return (a * (1 - c)).sum(-1), (a * w * sn).sum(-1), (a * w * w * c).sum(-1)


def disturbance(s: Ch3Scenario, t):
    """d(t), N m."""
    t = np.asarray(t, float)[..., None]
    d = s.disturbance
    return (np.asarray(d.amplitude) * np.sin(np.asarray(d.omega) * t + np.asarray(d.phase))).sum(-1)


def zero_dynamics_state(p: LinkParams, yd, u):
    """eta = u - (J/c) y' (normal form (3.5): eta' = -f / g does not contain v), rad."""
    return u - yd / input_gain(p)


# --------------------------------------------------------------------------- design


@dataclass(frozen=True)
class Ch3Design:
    """Design numbers of the law (3.33) for the example.

    Attributes:
        rho_coef: a_j of rho = a_k |u - y| + a_k3 |u - y|^3 + a_v |y'| + a_g |sin y| + rho_const, shape (4,).
        rho_const: Constant of rho: max |d| / J_min (times the margin), rad/s^2.
        k: Bound (3.10) on |g/g0 - 1| over the box.
        k_s: (3.31): max of |y_r'' - m1 e2 - f0| + rho over the region.
        mu1: (3.30) switching margin.
        s1: S1 = max |psi1| over the region.
        s2: S2 = max |psi2| over the region.
        g0: Nominal input gain c0/J0, 1/s.
    """

    rho_coef: np.ndarray
    rho_const: float
    k: float
    k_s: float
    mu1: float
    s1: float
    s2: float
    g0: float

    def rho(self, y, yd, u):
        """rho(x, z), rad/s^2 (broadcasts)."""
        defl = np.abs(u - y)
        a = self.rho_coef
        return a[0] * defl + a[1] * defl ** 3 + a[2] * np.abs(yd) + a[3] * np.abs(np.sin(y)) + self.rho_const

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable mapping."""
        return {k: (v.tolist() if isinstance(v, np.ndarray) else float(v)) for k, v in dataclasses.asdict(self).items()}


def _corners(s: Ch3Scenario):
    """All corners of the parameter box, as arrays of shape (64,) per parameter."""
    u = s.uncertainty
    grids = np.meshgrid(*[np.asarray(getattr(u, n), float) for n in PARAMS], indexing="ij")
    return {n: g.reshape(-1) for n, g in zip(PARAMS, grids)}


def design_ch3(s: Ch3Scenario) -> Ch3Design:
    """Computes rho, k, k_s, mu1, S1, S2 from the nominal model, the box and the region (pure).

    f - f0 = sum_j (p_j/J - p0_j/J0) phi_j + d/J is linear in each ratio, so the bound on each
    coefficient is its largest magnitude over the box's corners; the maxima over the region
    E_r x Y_R x Omega_z are taken on a grid that includes the region's corners.

    Raises:
        DesignError: k >= 1 (the input-gain uncertainty is too large for (3.29)).
    """
    c = s.controller
    nom = s.nominal
    cor = _corners(s)
    margin = 1.0 + c.design_margin
    inv_j = 1.0 / cor["inertia"]
    coef = np.array([
        np.max(np.abs(cor["stiffness"] * inv_j - nom.stiffness / nom.inertia)),
        np.max(np.abs(cor["stiffness_cubic"] * inv_j - nom.stiffness_cubic / nom.inertia)),
        np.max(np.abs((cor["coupling_damping"] + cor["link_damping"]) * inv_j
                      - (nom.coupling_damping + nom.link_damping) / nom.inertia)),
        np.max(np.abs(cor["gravity_torque"] * inv_j - nom.gravity_torque / nom.inertia)),
    ]) * margin
    rho_const = s.uncertainty.disturbance_max / s.uncertainty.inertia[0] * margin
    g0 = input_gain(nom)
    k = float(np.max(np.abs(cor["coupling_damping"] * inv_j / g0 - 1.0)))
    if k >= 1.0:
        raise DesignError(f"uncertainty: |g/g0 - 1| reaches {k:.3g} >= 1 over the box; (3.29) needs < 1 "
                          f"(narrow uncertainty.inertia or uncertainty.coupling_damping)")
    d = Ch3Design(coef, rho_const, k, 0.0, 0.0, 1.0, 1.0, g0)
    # Region grid: t over the reference (all combinations of its phases), e1, sigma, z.
    ns = c.design_samples
    t = _reference_times(s, 8 * ns)
    yr, yrd, yrdd = reference(s, t)
    e1 = np.linspace(-c.region_cz, c.region_cz, ns)
    sig = np.linspace(-c.region_cs, c.region_cs, ns)
    z = np.linspace(c.z_range[0], c.z_range[1], ns)
    T, E1, S, Z = np.meshgrid(np.arange(len(t)), e1, sig, z, indexing="ij", sparse=True)
    e2 = S - c.surface_slope * E1
    y, yd = yr[T] + E1, yrd[T] + e2
    f0 = drift(nom, y, yd, Z)
    a_term = yrdd[T] - c.surface_slope * e2 - f0
    rho = d.rho(y, yd, Z)
    k_s = float(np.max(np.abs(a_term) + rho)) * margin
    mu1 = c.mu1 or (k * k_s + 2.0 * c.reach_margin) / (1.0 - k)
    s1 = c.s1 or float(np.max(np.abs(a_term))) / g0 * margin
    s2 = c.s2 or float(np.max(rho + mu1)) / g0 * margin
    return dataclasses.replace(d, k_s=k_s, mu1=float(mu1), s1=float(s1), s2=float(s2))


def _reference_times(s: Ch3Scenario, count: int) -> np.ndarray:
    """Times covering the reference's range: one period of the slowest component, densely."""
    w_min = min(s.reference.omega)
    horizon = max(2 * math.pi / w_min, s.sim.duration)
    return np.linspace(0.0, horizon, count * max(1, int(round(horizon * max(s.reference.omega) / (2 * math.pi)))))


# --------------------------------------------------------------------------- simulation


@dataclass(frozen=True)
class Ch3Trajectory:
    """A batch of runs, one column per eps, sampled at the control rate (arrays of shape (T, E)).

    Attributes:
        eps: Observer parameters, shape (E,).
        t: Time, shape (T,), s.
        y: Output, rad.
        y_dot: Output rate y', rad/s.
        u: Actuator angle z1 = u, rad.
        v: Augmented input v = u', rad/s.
        y_r: Reference, shape (T,), rad.
        y_r_dot: Reference rate, shape (T,), rad/s.
        e1_hat: Estimate of e1.
        e2_hat: Estimate of e2.
        sigma_hat: m1 e1_hat + e2_hat.
        eta: Zero-dynamics state u - (J/c) y', rad.
    """

    eps: np.ndarray
    t: np.ndarray
    y: np.ndarray
    y_dot: np.ndarray
    u: np.ndarray
    v: np.ndarray
    y_r: np.ndarray
    y_r_dot: np.ndarray
    e1_hat: np.ndarray
    e2_hat: np.ndarray
    sigma_hat: np.ndarray
    eta: np.ndarray

    @property
    def e1(self) -> np.ndarray:
        """Tracking error y - y_r, shape (T, E)."""
        return self.y - self.y_r[:, None]

    @property
    def e2(self) -> np.ndarray:
        """Rate error y' - y_r', shape (T, E)."""
        return self.y_dot - self.y_r_dot[:, None]


def simulate_ch3(s: Ch3Scenario, design: Ch3Design | None = None) -> Ch3Trajectory:
    """Runs the closed loop at every eps of the scenario.

    Args:
        s: The scenario.
        design: Design numbers (default: :func:`design_ch3`).

    Returns:
        The batch trajectory.

    Raises:
        SimulationDiverged: a state left its sane range.
    """
    d = design or design_ch3(s)
    h = s.controller.control_dt
    n_steps = int(np.floor(s.sim.duration / h + 1e-9)) + 1
    t = np.arange(n_steps) * h
    yr, yrd, yrdd = reference(s, t)
    # d(t) on the RK4 stage grid (every half substep), computed once for all eps.
    n_sub = s.sim.plant_substeps
    dist = disturbance(s, np.arange(2 * n_steps * n_sub + 1) * (h / n_sub / 2))
    cols = [_simulate_one(s, d, eps, t, yr, yrd, yrdd, dist) for eps in s.eps]
    out = {k: np.stack([c[k] for c in cols], axis=1) for k in cols[0]}
    eta = zero_dynamics_state(s.plant, out["y_dot"], out["u"])
    return Ch3Trajectory(eps=np.asarray(s.eps, float), t=t, y_r=yr, y_r_dot=yrd, eta=eta, **out)


def _simulate_one(s: Ch3Scenario, d: Ch3Design, eps: float, t, yr, yrd, yrdd, dist) -> dict[str, np.ndarray]:
    """One eps. Scalar Python on purpose: for a 3-state plant it is several times faster than numpy."""
    c = s.controller
    p, nom = s.plant, s.nominal
    h = c.control_dt
    g = discretize(eps, c.alpha1, c.alpha2, h)
    (f00, f01), (f10, f11) = g.phi.tolist()
    ge0, ge1 = g.g_e.tolist()
    gd0, gd1 = g.g_d.tolist()
    gr0, gr1 = g.g_r.tolist()
    m1, cz, csp = c.surface_slope, c.region_cz, c.projection_cs
    zlo, zhi = c.z_range
    sgn = c.switching == "sgn"
    inv_mu = 1.0 / c.mu
    s1, s2, g0, mu1 = d.s1, d.s2, d.g0, d.mu1
    a_k, a_k3, a_v, a_g = d.rho_coef.tolist()
    rho_c = d.rho_const
    # Nominal drift f0 and the true acceleration, with their coefficients unpacked once.
    nk, nk3, nb, ng, nj = nom.stiffness, nom.stiffness_cubic, nom.coupling_damping + nom.link_damping, \
        nom.gravity_torque, 1.0 / nom.inertia
    pk, pk3, pc, pb, pg, pj = p.stiffness, p.stiffness_cubic, p.coupling_damping, p.link_damping, \
        p.gravity_torque, 1.0 / p.inertia
    sin = math.sin
    vmax = s.sim.max_abs_state

    def accel(y, yd, u, v, dd):
        defl = u - y
        return (pk * defl + pk3 * defl * defl * defl + pc * (v - yd) - pb * yd - pg * sin(y) + dd) * pj

    n_steps = len(t)
    n_sub = s.sim.plant_substeps
    hs = h / n_sub
    e0 = s.initial.e0
    y = float(yr[0] + e0[0])
    yd = float(yrd[0] + e0[1])
    u = float(s.initial.z0)
    x0, x1 = (float(v) for v in s.initial.e_hat0)
    e1_prev = d_prev = 0.0
    yr_l, yrd_l, yrdd_l, dist_l = yr.tolist(), yrd.tolist(), yrdd.tolist(), dist.tolist()
    names = ("y", "y_dot", "u", "v", "e1_hat", "e2_hat", "sigma_hat")
    out = {k: np.empty(n_steps) for k in names}
    buf = [[0.0] * n_steps for _ in names]
    by, byd, bu, bv, bx0, bx1, bsig = buf
    for k in range(n_steps):
        r, rd, rdd = yr_l[k], yrd_l[k], yrdd_l[k]
        e1 = y - r
        if k:
            de = e1 - e1_prev
            x0, x1 = (f00 * x0 + f01 * x1 + ge0 * e1_prev + gd0 * d_prev + gr0 * de,
                      f10 * x0 + f11 * x1 + ge1 * e1_prev + gd1 * d_prev + gr1 * de)
        e1_prev = e1
        # f0 and rho at the projection of (e_hat, z) onto E_s x Omega_z: globally bounded.
        p1 = cz if x0 > cz else (-cz if x0 < -cz else x0)
        sp = m1 * p1 + x1
        sp = csp if sp > csp else (-csp if sp < -csp else sp)
        zp = zhi if u > zhi else (zlo if u < zlo else u)
        yp, ypd = r + p1, rd + sp - m1 * p1
        defl = zp - yp
        f0 = (nk * defl + nk3 * defl * defl * defl - nb * ypd - ng * sin(yp)) * nj
        adefl = abs(defl)
        rho = a_k * adefl + a_k3 * adefl * adefl * adefl + a_v * abs(ypd) + a_g * abs(sin(yp)) + rho_c
        sigma = m1 * x0 + x1
        psi1 = (rdd - m1 * x1 - f0) / g0
        psi2 = -(rho + mu1) / g0
        if sgn:
            sw = 1.0 if sigma > 0 else (-1.0 if sigma < 0 else 0.0)
        else:
            sw = sigma * inv_mu
            sw = 1.0 if sw > 1 else (-1.0 if sw < -1 else sw)
        v = (s1 if psi1 > s1 else (-s1 if psi1 < -s1 else psi1)) + \
            (s2 if psi2 > s2 else (-s2 if psi2 < -s2 else psi2)) * sw
        d_prev = f0 + g0 * v - rdd
        by[k], byd[k], bu[k], bv[k], bx0[k], bx1[k], bsig[k] = y, yd, u, v, x0, x1, sigma
        for j in range(n_sub):
            i2 = 2 * (k * n_sub + j)
            da, db, dc = dist_l[i2], dist_l[i2 + 1], dist_l[i2 + 2]
            hh = 0.5 * hs
            k1y, k1v = yd, accel(y, yd, u, v, da)
            k2y, k2v = yd + hh * k1v, accel(y + hh * k1y, yd + hh * k1v, u + hh * v, v, db)
            k3y, k3v = yd + hh * k2v, accel(y + hh * k2y, yd + hh * k2v, u + hh * v, v, db)
            k4y, k4v = yd + hs * k3v, accel(y + hs * k3y, yd + hs * k3v, u + hs * v, v, dc)
            y += hs / 6 * (k1y + 2 * k2y + 2 * k3y + k4y)
            yd += hs / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
            u += hs * v
        if not (abs(y) <= vmax and abs(yd) <= vmax and abs(u) <= vmax):  # also catches NaN
            raise SimulationDiverged(f"eps = {eps:g}: |state| exceeds sim.max_abs_state = {vmax:g} "
                                     f"at t = {t[k]:.4f} s")
    for name, b in zip(names, buf):
        out[name][:] = b
    return out


def ch3_metrics(s: Ch3Scenario, d: Ch3Design, tr: Ch3Trajectory) -> dict:
    """Per-eps boundedness and ultimate-error numbers, and the fitted slope of log e vs log eps."""
    a, b = s.window
    w = (tr.t >= a - 1e-12) & (tr.t <= b + 1e-12)
    e1 = np.abs(tr.e1)
    ult = e1[w].max(axis=0)
    per = {}
    for j, eps in enumerate(tr.eps):
        per[f"eps={eps:g}"] = {
            "ultimate_abs_e1": float(ult[j]),
            "ultimate_rms_e1": float(np.sqrt(np.mean(tr.e1[w, j] ** 2))),
            "peak_abs_e1": float(e1[:, j].max()),
            "peak_abs_y": float(np.abs(tr.y[:, j]).max()),
            "peak_abs_y_dot": float(np.abs(tr.y_dot[:, j]).max()),
            "peak_abs_u": float(np.abs(tr.u[:, j]).max()),
            "peak_abs_v": float(np.abs(tr.v[:, j]).max()),
            "peak_abs_e2_hat": float(np.abs(tr.e2_hat[:, j]).max()),
            "peak_abs_eta": float(np.abs(tr.eta[:, j]).max()),
            "ultimate_abs_eta": float(np.abs(tr.eta[w, j]).max()),
        }
    slope, intercept = np.polyfit(np.log(tr.eps), np.log(ult), 1) if len(tr.eps) > 1 else (float("nan"), 0.0)
    return {"name": s.name, "window": [a, b], "design": d.to_dict(), "per_eps": per,
            "ultimate_error_slope_vs_eps": float(slope), "ultimate_error_fit_intercept": float(intercept)}


@dataclass(frozen=True)
class Ch3Results:
    """What :func:`run_ch3` produced.

    Attributes:
        scenario: The resolved scenario.
        design: Design numbers used.
        trajectory: All eps.
        metrics: See :func:`ch3_metrics`.
        directory: Output directory, or None.
        figures: PNG paths.
    """

    scenario: Ch3Scenario
    design: Ch3Design
    trajectory: Ch3Trajectory
    metrics: dict
    directory: Path | None = None
    figures: tuple[Path, ...] = ()


def run_ch3(path_or_scenario=None, out_dir: str | Path | None = None, *, overrides: dict[str, Any] | None = None,
            record: bool = True, figures: bool = True) -> Ch3Results:
    """Designs and runs a Chapter 3 scenario at all its eps.

    Writes ``out_dir/<name>/{metrics.json, scenario.json, recording.rrd, figures/ch3_*.png}`` unless
    ``out_dir`` is None, atomically (:func:`vsc_robot.outputs.atomic_dir`); the output directory is
    checked before anything is simulated.

    Args:
        path_or_scenario: TOML path, a name in ``scenarios/``, a :class:`Ch3Scenario`, or None
            (``scenarios/ch3_sea_tracking.toml``).
        out_dir: Parent output directory, or None.
        overrides: Dotted field name -> value.
        record: Write the Rerun recording.
        figures: Write the PNG figures.
    """
    from vsc_robot import outputs, preflight

    s = _as_scenario(path_or_scenario, overrides)
    if out_dir is not None:
        preflight.check_out_root(out_dir, "output directory")
        outputs.check_target(out_dir, s.name)
    d = design_ch3(s)
    tr = simulate_ch3(s, d)
    m = ch3_metrics(s, d, tr)
    if out_dir is None:
        return Ch3Results(s, d, tr, m)
    figs = outputs.write_chapter_run(
        out_dir, s.name, s.to_dict(), m,
        (lambda path: _write_recording(path, s, tr)) if record else None,
        (lambda fig_dir: _write_figures(fig_dir, s, tr, m)) if figures else None)
    return Ch3Results(s, d, tr, m, Path(out_dir) / s.name, figs)


#: Signals of the recording, in batch order (one entity per eps): y rad, log10 |e1| (e1 = y - y_r, rad),
#: e2_hat rad/s, sigma_hat rad/s, u rad (the actuator angle), v = u' rad/s, eta rad.
RECORDED = ("y", "log10_abs_e1", "e2_hat", "sigma_hat", "u", "v", "eta")
#: Views of the recording: title -> the signals it shows, every eps overlaid (plus y_r in the first).
_VIEWS = {"output y (grey: reference y_r), rad": ("y",), "tracking error log10 |e1|, e1 in rad": ("log10_abs_e1",),
          "estimate e2_hat (peaks like 1/eps), rad/s, first 0.5 s": ("e2_hat",),
          "sigma_hat, rad/s, first 0.5 s": ("sigma_hat",),
          "actuator angle u, rad": ("u",), "augmented input v = u', rad/s": ("v",),
          "zero-dynamics state eta = u - (J/c) y', rad": ("eta",)}
_LOG_FLOOR = 1e-9  # rad: |e1| = 0 is drawn at the floor


def _recorded_values(tr: Ch3Trajectory, j: int) -> np.ndarray:
    """The :data:`RECORDED` signals at the j-th eps, shape (T, 7)."""
    return np.column_stack([tr.y[:, j], np.log10(np.maximum(np.abs(tr.e1[:, j]), _LOG_FLOOR)), tr.e2_hat[:, j],
                            tr.sigma_hat[:, j], tr.u[:, j], tr.v[:, j], tr.eta[:, j]])


def _write_recording(path: Path, s: Ch3Scenario, tr: Ch3Trajectory) -> None:
    """Every eps in one .rrd: ``ch3/eps_<eps>`` holds the :data:`RECORDED` signals as one Scalars batch per sample
    (full control rate, exact), ``ch3/y_r`` the reference; the blueprint shows each signal with the eps overlaid."""
    import rerun as rr
    import rerun.blueprint as rrb

    from vsc_robot.recording import TIMELINE, sim_time_ns

    rec = rr.RecordingStream("vsc_robot_ch3", recording_id=s.name)
    rec.save(str(path))
    try:
        idx = [rr.TimeColumn(TIMELINE, duration=sim_time_ns(tr.t).astype("timedelta64[ns]"))]
        rec.send_columns("ch3/y_r", indexes=idx, columns=rr.Scalars.columns(scalars=tr.y_r))
        rec.log("ch3/y_r", rr.SeriesLines(colors=[[190, 190, 190]], names=["y_r"], widths=[1.5]), static=True)
        shades = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]]  # viridis, dark first
        entities = []
        for j, eps in enumerate(tr.eps):
            entity = f"ch3/eps_{eps:g}"
            entities.append(entity)
            values = _recorded_values(tr, j)
            rec.send_columns(entity, indexes=idx, columns=rr.Scalars.columns(
                scalars=np.ascontiguousarray(values).reshape(-1)).partition(np.full(len(tr.t), len(RECORDED))))
            colour = shades[int(round(j * (len(shades) - 1) / max(1, len(tr.eps) - 1)))]
            rec.log(entity, rr.SeriesLines(colors=[colour] * len(RECORDED),
                                           names=[f"eps={eps:g}: {nm}" for nm in RECORDED],
                                           widths=[1.5] * len(RECORDED), aggregation_policy="minmax"), static=True)
        views = []
        for title, shown in _VIEWS.items():
            mask = [nm in shown for nm in RECORDED]
            contents = [f"+ /{e}" for e in entities] + (["+ /ch3/y_r"] if "y" in shown else [])
            # The observer's peaking is over in a few eps: those views open on its first half second.
            axis_x = rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.absolute(seconds=0.0),
                                                           end=rrb.TimeRangeBoundary.absolute(seconds=0.5))) \
                if title.endswith("first 0.5 s") else None
            views.append(rrb.TimeSeriesView(
                name=title, origin="/", contents=contents, axis_x=axis_x,
                plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightBottom, visible=False),
                overrides={e: rr.SeriesLines.from_fields(visible_series=mask) for e in entities}))
        key = "\n".join(f"- eps = {eps:g} s" for eps in tr.eps)
        rec.log("info", rr.TextDocument(
            f"# {s.name}\n\nChapter 3: output tracking with zero dynamics (series-elastic link). One colour per "
            f"eps, from dark (largest) to light (smallest):\n\n{key}\n\nThe ultimate error shrinks with eps while "
            "eta stays bounded; the estimate e2_hat peaks like 1/eps, the plant does not.",
            media_type="text/markdown"), static=True)
        main = rrb.Horizontal(rrb.Grid(*views, grid_columns=2), rrb.TextDocumentView(name="about", origin="/info"),
                              column_shares=[4, 1])
        rec.send_blueprint(rrb.Blueprint(main, rrb.TimePanel(state="collapsed", timeline=TIMELINE,
                                                             play_state="following"),
                                         rrb.SelectionPanel(state="collapsed"), rrb.BlueprintPanel(state="collapsed"),
                                         auto_views=False))
        rec.flush()
    finally:
        rec.disconnect()


def _write_figures(out: Path, s: Ch3Scenario, tr: Ch3Trajectory, m: dict) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    cmap = plt.get_cmap("viridis")
    cols = [cmap(x) for x in np.linspace(0.0, 0.85, len(tr.eps))]
    fig, axs = plt.subplots(2, 2, figsize=(11, 7))
    j_small = int(np.argmin(tr.eps))
    axs[0, 0].plot(tr.t, tr.y_r, color="k", lw=1.2, label="y_r")
    axs[0, 0].plot(tr.t, tr.y[:, j_small], color=cols[j_small], lw=0.9, ls="--", label=f"y, eps={tr.eps[j_small]:g}")
    axs[0, 0].set(xlabel="time (s)", ylabel="rad", title="output and reference")
    for j, eps in enumerate(tr.eps):
        axs[0, 1].semilogy(tr.t, np.abs(tr.e1[:, j]) + 1e-9, color=cols[j], lw=0.6, label=f"eps={eps:g}")
        axs[1, 0].plot(tr.t, tr.eta[:, j], color=cols[j], lw=0.8, label=f"eps={eps:g}")
        # v chatters at the control rate; its 20 ms moving average is the equivalent control.
        n_avg = max(1, int(round(0.02 / (tr.t[1] - tr.t[0]))))
        v_avg = np.convolve(tr.v[:, j], np.ones(n_avg) / n_avg, mode="same")
        if j == j_small:
            axs[1, 1].plot(tr.t, tr.v[:, j], color="0.85", lw=0.3, label=f"v raw, eps={eps:g}", zorder=0)
        axs[1, 1].plot(tr.t, v_avg, color=cols[j], lw=0.8, label=f"eps={eps:g} (20 ms mean)")
    a, b = s.window
    axs[0, 1].axvspan(a, b, color="0.9", zorder=0)
    axs[0, 1].set(xlabel="time (s)", ylabel="|e1| (rad)", title="tracking error (grey: ultimate window)",
                  ylim=(1e-6, 1.0))
    axs[1, 0].set(xlabel="time (s)", ylabel="eta (rad)", title="zero-dynamics state eta = u - (J/c) y'")
    axs[1, 1].set(xlabel="time (s)", ylabel="v = u' (rad/s)", title="augmented input v (grey: raw, chattering)")
    for ax in axs.flat:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{s.name}: Chapter 3 output-feedback tracking")
    fig.tight_layout()
    p = out / "ch3_signals.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    # Ultimate error vs eps, log-log with the fitted slope.
    ult = np.array([m["per_eps"][f"eps={e:g}"]["ultimate_abs_e1"] for e in tr.eps])
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.loglog(tr.eps, ult, "o-", label="max |e1| over the window")
    slope, icpt = m["ultimate_error_slope_vs_eps"], m["ultimate_error_fit_intercept"]
    ax.loglog(tr.eps, np.exp(icpt) * tr.eps ** slope, "k--", lw=0.8, label=f"fit: slope {slope:.2f}")
    ax.loglog(tr.eps, ult[0] * np.sqrt(tr.eps / tr.eps[0]), ":", color="0.5", label="sqrt(eps) (Theorem 3.1)")
    ax.set(xlabel="eps (s)", ylabel="ultimate |e1| (rad)", title="ultimate tracking error vs eps")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    p = out / "ch3_error_vs_eps.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths
