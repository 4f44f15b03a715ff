"""The thesis' law (Chapter 4, (4.19)-(4.20) in its simulated form): globally bounded, per joint.

Per joint i, on the estimates (e1_hat, e2_hat) and with sigma_i = m_i e1_hat_i + e2_hat_i,

    u_i   = theta_d''_i - sat[Sa_min_i, Sa_max_i](m_i e2_hat_i + F01_i(p))
            - F02_i(p) - sat[Sb_min_i, Sb_max_i](rho_i + beta_i) * s(sigma_i)
    tau   = H0(p) u,     then tau_i <- sat[-L_i, L_i](tau_i) with the actuator limits L (if any)

where s = sgn (``switching = "sgn"``) or s(x) = sat(x / mu) (``"sat"``, boundary layer mu),
rho_i = c_i + sum_{j<=k} a_ijk |qd_j qd_k| with qd = theta_d' + e2_hat, and F01 = -H0^-1 C0 qd,
F02 = -H0^-1 g0 the nominal velocity and gravity terms. ``p`` is where the nominal functions are
evaluated: the estimate projected radially onto Omega_s = {|e1| <= c_z, |sigma| <= c_s}
(componentwise or Euclidean norms), which keeps F0 bounded while the observer peaks
(``projection = "none"`` evaluates at the raw estimate). Both saturations and the projection make
the control globally bounded: that is what prevents the observer's peaking from reaching the plant.

Implementation: Pinocchio gives H0(p), C0 v_p + g0 and g0 at p in one pass; with a Cholesky
factor of H0, F01 = -H0^-1 (C0 v_p), F02 = -H0^-1 g0. With w = theta_d'' - sat_a - sat_b s(sigma),
u = w - F02 and tau = H0 u = H0 w + g0; the estimator's model input is
d = -theta_d'' + F0 + G0 tau = -theta_d'' + F01 + w, or, when a limit clamped tau,
-theta_d'' + F01 + F02 + H0^-1 tau (the torque actually applied).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from vsc_robot.laws.common import cholesky_solve, cholesky_solve2, cholesky_upper, mass_times_plus
from vsc_robot.layout import rows
from vsc_robot.parts import own_table, param

ROWS = rows("Oh1994Rows",
            # per-joint parameters
            "surface_slope", "beta", "rho_const", "sat_a_min", "sat_a_max", "sat_b_min", "sat_b_max", "tau_max",
            # scalar parameters (same value in every column)
            "projection_cs", "projection_cz", "euclidean", "radial", "boundary_layer", "mu",
            # signals logged per step
            "sigma_hat", "u", "sat_a", "sat_b",
            # scratch
            "f01", "f02", "w", "qd_hat", "tmp", "tmp2", "rho")
SIGNALS = ("sigma_hat", "u", "sat_a", "sat_b")
SIGNAL_INFO = {
    "sigma_hat": ("sliding variable on the estimates m e1_hat + e2_hat", "rad/s"),
    "u": ("law output u (tau = H0 u)", "rad/s^2"),
    "sat_a": ("sat(m e2_hat + F01) active (0/1)", "-"),
    "sat_b": ("sat(rho + beta) active (0/1)", "-"),
}


@dataclass(frozen=True)
class Design:
    """The law's design: its numbers (per joint unless stated) and, when :mod:`vsc_robot.design` synthesized
    them, the synthesis' evidence (the one design type of the thesis' law: what ``vsc-robot design`` prints and
    what a run uses).

    Given by a scenario (``[controller.oh1994]``'s ``beta``, ``rho_*``, ``sat_*``, all of them), a design has
    the numbers only and the evidence fields are None; :func:`vsc_robot.design.synthesize` fills both.

    Attributes:
        surface_slope: m_i, shape (n,), 1/s.
        beta: beta_i of (4.18), shape (n,).
        rho_const: c_i of rho_i = c_i + sum_{j<=k} a_ijk |qd_j qd_k|, shape (n,).
        rho_quad: a_ijk, shape (n, n(n+1)/2), over pairs j <= k in row-major order (np.triu_indices).
        sat_a_min: Sa_min, shape (n,).
        sat_a_max: Sa_max, shape (n,).
        sat_b_min: Sb_min, shape (n,).
        sat_b_max: Sb_max, shape (n,).
        N: Assumption 4.1 bound (margin included), shape (n, n); None: not synthesized.
        k_s: (4.17) bound, shape (n,); None: not synthesized.
        gamma: gamma of (4.18), shape (n,); None: not synthesized.
        region: Omega_r used (:class:`vsc_robot.design.Region`); None: not synthesized.
        payload_nominal: m_nom, kg; None: not synthesized.
        payload_range: (m_min, m_max), kg; None: not synthesized.
        minors: Leading principal minors of I - N, shape (n,); None: not synthesized.
        rho_worst_ratio: max |F_i - F0_i| / rho_i on fresh samples, shape (n,) (<= 1: rho bounds); None: not
            synthesized.
        margin: Relative margin applied; None: not synthesized.
        raw: The same quantities before the margin (for comparison with the thesis), as arrays.
        seconds: Wall time of the synthesis, s (0: not synthesized).
        options: Sampling options used (:class:`vsc_robot.design.DesignOptions`); None: not synthesized.
    """

    surface_slope: np.ndarray
    beta: np.ndarray
    rho_const: np.ndarray
    rho_quad: np.ndarray
    sat_a_min: np.ndarray
    sat_a_max: np.ndarray
    sat_b_min: np.ndarray
    sat_b_max: np.ndarray
    N: np.ndarray | None = None
    k_s: np.ndarray | None = None
    gamma: np.ndarray | None = None
    region: object | None = None
    payload_nominal: float | None = None
    payload_range: tuple[float, float] | None = None
    minors: np.ndarray | None = None
    rho_worst_ratio: np.ndarray | None = None
    margin: float | None = None
    raw: dict = field(default_factory=dict)
    seconds: float = 0.0
    options: object | None = None

    @property
    def synthesized(self) -> bool:
        """True when :func:`vsc_robot.design.synthesize` computed the design (its evidence is set)."""
        return self.N is not None

    def rho(self, qd: np.ndarray) -> np.ndarray:
        """rho_i(qd) for velocities of shape (..., n)."""
        j, k = np.triu_indices(qd.shape[-1])
        return self.rho_const + np.abs(qd[..., j] * qd[..., k]) @ self.rho_quad.T


@dataclass(frozen=True)
class Oh1994Params:
    """The law's parameters.

    Attributes:
        design: Gains and saturation levels (:class:`Design`).
        switching: ``"sgn"`` or ``"sat"``.
        mu: Boundary-layer width for ``"sat"``, rad/s.
        projection_cs: Omega_s bound on sigma, rad/s.
        projection_cz: Omega_s bound on e1, rad.
        region_norm: ``"componentwise"`` (max-norm) or ``"euclidean"``, of Omega_s.
        projection: ``"radial"`` or ``"none"``.
    """

    design: Design
    switching: str = "sgn"
    mu: float = 0.05
    projection_cs: float = 1.2
    projection_cz: float = 0.5
    region_norm: str = "componentwise"
    projection: str = "radial"


def prepare(params: Oh1994Params, nominal, path, n: int, h: float,
            tau_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parameter rows, and ``mat`` = [Cholesky scratch (n, n) | rho_quad (n, n(n+1)/2)]."""
    d = params.design
    st = np.zeros((len(ROWS), n))
    for name in ("surface_slope", "beta", "rho_const", "sat_a_min", "sat_a_max", "sat_b_min", "sat_b_max"):
        st[getattr(ROWS, name)] = getattr(d, name)
    st[ROWS.tau_max] = tau_max
    st[ROWS.projection_cs] = params.projection_cs
    st[ROWS.projection_cz] = params.projection_cz
    st[ROWS.euclidean] = 1.0 if params.region_norm == "euclidean" else 0.0
    st[ROWS.radial] = 1.0 if params.projection == "radial" else 0.0
    st[ROWS.boundary_layer] = 1.0 if params.switching == "sat" else 0.0
    st[ROWS.mu] = params.mu
    rho_quad = np.ascontiguousarray(d.rho_quad, dtype=float).reshape(n, -1)
    return st, np.concatenate([np.zeros((n, n)), rho_quad], axis=1)


def reset(st: np.ndarray, mat: np.ndarray) -> None:
    """Clears the signals and scratch (the law has no state between steps)."""
    st[ROWS.sigma_hat:] = 0.0
    mat[:, :mat.shape[0]] = 0.0


@numba.njit(cache=True, nogil=True, inline="always")
def evaluation_point(st, mat, theta_d, theta_d_dot, e1_hat, e2_hat, q_eval, v_eval):
    """p: the estimate projected radially onto Omega_s (or the estimate itself without projection)."""
    n = st.shape[1]
    scale1 = 1.0
    scale2 = 1.0
    euclid = st[ROWS.euclidean, 0] > 0.0
    if st[ROWS.radial, 0] > 0.0:
        n1 = 0.0
        for i in range(n):
            x = e1_hat[i]
            n1 = n1 + x * x if euclid else max(n1, abs(x))
        if euclid:
            n1 = math.sqrt(n1)
        if n1 > st[ROWS.projection_cz, 0]:
            scale1 = st[ROWS.projection_cz, 0] / n1
        ns = 0.0
        for i in range(n):
            x = st[ROWS.surface_slope, i] * e1_hat[i] * scale1 + e2_hat[i]
            ns = ns + x * x if euclid else max(ns, abs(x))
        if euclid:
            ns = math.sqrt(ns)
        if ns > st[ROWS.projection_cs, 0]:
            scale2 = st[ROWS.projection_cs, 0] / ns
    for i in range(n):
        m = st[ROWS.surface_slope, i]
        p1 = e1_hat[i] * scale1
        p2 = (m * p1 + e2_hat[i]) * scale2 - m * p1
        q_eval[i] = theta_d[i] + p1
        v_eval[i] = theta_d_dot[i] + p2


@numba.njit(cache=True, nogil=True, inline="always")
def command(k, st, mat, theta_d, theta_d_dot, theta_d_ddot, e1_hat, e2_hat, h0, nle, g0, tau, d_model):
    """The saturated law (module docstring); writes tau, d_model and the signal rows."""
    n = st.shape[1]
    chol = mat[:, :n]
    rho_quad = mat[:, n:]
    f01 = st[ROWS.f01]
    f02 = st[ROWS.f02]
    tmp = st[ROWS.tmp]
    tmp2 = st[ROWS.tmp2]
    cholesky_upper(h0, chol)
    for i in range(n):
        tmp[i] = g0[i] - nle[i]  # -C0 v
        tmp2[i] = -g0[i]
    cholesky_solve2(chol, tmp, tmp2, f01, f02)
    qd_hat = st[ROWS.qd_hat]
    for i in range(n):
        qd_hat[i] = theta_d_dot[i] + e2_hat[i]
    # rho_i = c_i + sum_p a_ip |qd_j qd_k| over the pairs p = (j <= k) in row-major order (np.triu_indices):
    # each joint's sum in that order (bit for bit the per-joint loop), all joints' sums advanced together.
    rho = st[ROWS.rho]
    for i in range(n):
        rho[i] = st[ROWS.rho_const, i]
    p = 0
    for j in range(n):
        for kk in range(j, n):
            pair = abs(qd_hat[j] * qd_hat[kk])
            for i in range(n):
                rho[i] += rho_quad[i, p] * pair
            p += 1
    boundary_layer = st[ROWS.boundary_layer, 0] > 0.0
    mu = st[ROWS.mu, 0]
    for i in range(n):
        m = st[ROWS.surface_slope, i]
        e1h = e1_hat[i]
        e2h = e2_hat[i]
        sigma = m * e1h + e2h
        a_raw = m * e2h + f01[i]
        a = min(max(a_raw, st[ROWS.sat_a_min, i]), st[ROWS.sat_a_max, i])
        b_raw = rho[i] + st[ROWS.beta, i]
        b = min(max(b_raw, st[ROWS.sat_b_min, i]), st[ROWS.sat_b_max, i])
        if boundary_layer:
            sw = min(max(sigma / mu, -1.0), 1.0)
        else:
            sw = 1.0 if sigma > 0.0 else (-1.0 if sigma < 0.0 else 0.0)
        th_dd = theta_d_ddot[i]
        w = th_dd - a - b * sw
        st[ROWS.w, i] = w
        d_model[i] = -th_dd + f01[i] + w
        st[ROWS.sigma_hat, i] = sigma
        st[ROWS.u, i] = w - f02[i]
        st[ROWS.sat_a, i] = 1.0 if a != a_raw else 0.0
        st[ROWS.sat_b, i] = 1.0 if b != b_raw else 0.0
    # tau = H0 u = H0 w + g0, within the actuator limits.
    if mass_times_plus(h0, st[ROWS.w], g0, st[ROWS.tau_max], tau):
        # The estimator's model input with the torque actually applied: -theta_d'' + F01 + F02 + H0^-1 tau.
        cholesky_solve(chol, tau, tmp)
        for i in range(n):
            d_model[i] = -theta_d_ddot[i] + f01[i] + f02[i] + tmp[i]


# --------------------------------------------------------------------------- configuration and properties

#: The design numbers a scenario may give (``[controller.oh1994]``); those it leaves empty are computed by
#: :mod:`vsc_robot.design`.
DESIGN_FIELDS = ("beta", "rho_const", "rho_quad", "sat_a_min", "sat_a_max", "sat_b_min", "sat_b_max")

_PER_JOINT = "a list of one number per joint (empty: computed by the design)"


@dataclass(frozen=True)
class Config:
    """The ``[controller.oh1994]`` table: the fields only this law reads.

    The fields another law also reads stay ``[controller]``'s: ``surface_slope`` (super_twisting's surface too),
    ``region_cs`` / ``region_cz`` (every law's region of interest: the tuning rules' error-acceleration bound,
    super_twisting's reaching rule), ``projection_cs`` / ``projection_cz`` / ``nominal_projection`` (the
    super_twisting and robust_torque laws project their estimates onto the same Omega_s), ``bandwidth`` /
    ``damping_ratio`` (pd_gravity, computed_torque) and ``control_dt`` (every run).

    Attributes:
        switching: ``"sgn"`` (discontinuous) or ``"sat"`` (sat(sigma / mu)).
        mu: Boundary-layer width for ``"sat"``, rad/s (> 0).
        beta: beta_i of the switching gain rho_i + beta_i, one per joint (>= 0); empty: computed.
        rho_const: c_i of rho_i = c_i + sum_{j<=k} a_ijk |qd_j qd_k|, one per joint; empty: computed.
        rho_quad: a_ijk per joint i, flattened over j <= k (row-major upper triangle); empty: computed.
        sat_a_min: Lower level of sat(m e2 + F01), one per joint; empty: computed.
        sat_a_max: Upper level of sat(m e2 + F01), one per joint (>= sat_a_min); empty: computed.
        sat_b_min: Lower level of sat(rho + beta), one per joint (>= 0); empty: computed.
        sat_b_max: Upper level of sat(rho + beta), one per joint (>= sat_b_min); empty: computed.
        gamma: gamma of beta = (I - N)^-1 (N k_s + gamma), one per joint (> 0), used when beta is computed;
            empty: (I - N) gamma = 1.
        region_norm: ``"componentwise"`` or ``"euclidean"``: the norm of the region of interest and of
            Omega_s in this law's projection and design (the other laws' regions are componentwise).
        design_domain: Configurations N is bounded over when computed: ``"limits"`` (all, within the joint
            ranges) or ``"region"`` (theta_d(t) + e1 with e in Omega_r: less conservative).
        design_margin: Relative safety margin on computed N, rho, k_s and saturation levels (>= 0).
    """

    switching: str = param("sgn", allowed="'sgn' or 'sat'", ok=lambda x: x in ("sgn", "sat"))
    mu: float = param(0.05, unit="rad/s", allowed="> 0 rad/s", ok=lambda x: x > 0)
    beta: tuple[float, ...] = param((), unit="rad/s^2", allowed=">= 0 per joint", ok=lambda x: x >= 0,
                                    per_joint=True)
    rho_const: tuple[float, ...] = param((), unit="rad/s^2", allowed=_PER_JOINT, per_joint=True)
    rho_quad: tuple[tuple[float, ...], ...] = param((), unit="1/rad", allowed="n lists of n(n+1)/2 coefficients")
    sat_a_min: tuple[float, ...] = param((), unit="rad/s^2", allowed=_PER_JOINT, per_joint=True)
    sat_a_max: tuple[float, ...] = param((), unit="rad/s^2", allowed=_PER_JOINT, per_joint=True)
    sat_b_min: tuple[float, ...] = param((), unit="rad/s^2", allowed=">= 0 per joint", ok=lambda x: x >= 0,
                                         per_joint=True)
    sat_b_max: tuple[float, ...] = param((), unit="rad/s^2", allowed=_PER_JOINT, per_joint=True)
    gamma: tuple[float, ...] = param((), unit="rad/s^2", allowed="> 0 per joint", ok=lambda x: x > 0,
                                     per_joint=True)
    region_norm: str = param("componentwise", allowed="'componentwise' or 'euclidean'",
                             ok=lambda x: x in ("componentwise", "euclidean"))
    design_domain: str = param("limits", allowed="'limits' or 'region'", ok=lambda x: x in ("limits", "region"))
    design_margin: float = param(0.05, allowed=">= 0", ok=lambda x: x >= 0)


def table(s) -> Config:
    """The scenario's ``[controller.oh1994]`` table (its defaults when the file gives none)."""
    import sys

    return own_table(s, sys.modules[__name__])


def check_table(where: str, config: Config) -> None:
    """The table's checks across fields (each field's own are its metadata's).

    Raises:
        vsc_robot.errors.ScenarioError: naming the field and what it must be.
    """
    from vsc_robot.typed_toml import check_field

    c = config
    if c.sat_a_min and c.sat_a_max:
        check_field(all(a <= b for a, b in zip(c.sat_a_min, c.sat_a_max)), f"{where}.sat_a_max",
                    f">= {where}.sat_a_min per joint", list(c.sat_a_max))
    if c.sat_b_min and c.sat_b_max:
        check_field(all(a <= b for a, b in zip(c.sat_b_min, c.sat_b_max)), f"{where}.sat_b_max",
                    f">= {where}.sat_b_min per joint", list(c.sat_b_max))


def check_table_dims(where: str, config: Config, n_joints: int) -> None:
    """The table's shapes that the per-joint metadata cannot state: ``rho_quad``'s n lists of n(n+1)/2."""
    from vsc_robot.typed_toml import check_field

    if config.rho_quad:
        npairs = n_joints * (n_joints + 1) // 2
        check_field(len(config.rho_quad) == n_joints and all(len(r) == npairs for r in config.rho_quad),
                    f"{where}.rho_quad", f"{n_joints} lists of {npairs} coefficients (j <= k)",
                    [list(r) for r in config.rho_quad])


#: A sliding-mode law: the ultimate window waits for the reaching phase.
SLIDING = True
#: The law has a design (``vsc-robot design`` prints it; :func:`design_of` reads it off the parameters).
HAS_DESIGN = True


def scenario_design(s, rules) -> Design:
    """The design: the synthesized one (``rules.thesis_design()``: :func:`vsc_robot.design.design_for_scenario`,
    memoized) when the scenario gives none of its numbers; else the numbers, the scenario's where given and the
    synthesis' for the rest (a design without the synthesis' evidence: it is not the synthesized one)."""
    t = table(s)
    given = {k: getattr(t, k) for k in DESIGN_FIELDS}
    if not any(given.values()):
        return rules.thesis_design()
    if not all(given.values()):
        computed = rules.thesis_design()
        fields = {k: (np.asarray(v, float) if v else getattr(computed, k)) for k, v in given.items()}
    else:
        fields = {k: np.asarray(v, float) for k, v in given.items()}
    return Design(surface_slope=np.asarray(s.controller.surface_slope, float), **fields)


def from_config(config: Config, s, nominal, path, rules) -> Oh1994Params:
    """The law with the scenario's design numbers, computed where the scenario leaves them."""
    c = s.controller
    return Oh1994Params(design=scenario_design(s, rules), switching=config.switching, mu=config.mu,
                        projection_cs=c.projection_cs, projection_cz=c.projection_cz, region_norm=config.region_norm,
                        projection=c.nominal_projection)


def design_of(params: Oh1994Params) -> Design:
    """The design the parameters carry (the one route to a run's design: ``vsc_robot.build.design_of``)."""
    return params.design


def with_design(params: Oh1994Params, design: Design) -> Oh1994Params:
    """The same law with other design numbers."""
    import dataclasses

    return dataclasses.replace(params, design=design)


def accel_authority(s, params: Oh1994Params, rules) -> np.ndarray:
    """The error acceleration this law can command in the region of interest, rad/s^2, shape (n,):
    m (c_s + m c_z) + Sb_max."""
    c = s.controller
    m = np.asarray(c.surface_slope, float)
    return m * (c.region_cs + m * c.region_cz) + np.asarray(params.design.sat_b_max, float)


def error_time_constant(s) -> float:
    """On sigma = m e1 + e2 = 0, e1' = -m e1: 1 / min m, s."""
    return 1.0 / min(s.controller.surface_slope)


def run_label(s) -> str:
    """What the run summary's head line adds for this law."""
    t = table(s)
    return f", switching={t.switching}" + (f" mu={t.mu:g} rad/s" if t.switching == "sat" else "")


def metrics_fields(s) -> dict:
    """Identification fields the run's metrics carry for this law."""
    t = table(s)
    return {"mu": t.mu if t.switching == "sat" else None, "switching": t.switching}


#: The dotted field of the continuous law's boundary layer.
MU_FIELD = "controller.oh1994.mu"
#: The dotted field of the switching function.
SWITCHING_FIELD = "controller.oh1994.switching"


def boundary_layer_field(s) -> str | None:
    """The dotted field of the law's boundary layer when it has one (the continuous law), else None."""
    return MU_FIELD if table(s).switching == "sat" else None


def design_source(s) -> str:
    """Where the law's numbers of a run come from: the scenario's ``[controller.oh1994]`` or the design module."""
    from vsc_robot import tables

    t = table(s)
    given = [k for k in DESIGN_FIELDS if getattr(t, k)]
    if len(given) == len(DESIGN_FIELDS):
        return f"design: scenario's numbers (controller.oh1994.beta = {tables.vector(t.beta)}, rho_*, sat_*)"
    if not given:
        return "design: computed from the nominal model (vsc-robot design prints it)"
    missing = [k for k in DESIGN_FIELDS if k not in given]
    return f"design: scenario's {', '.join(given)}; computed {', '.join(missing)} (vsc-robot design prints them)"


def tuned_fields(params: Oh1994Params, n: int) -> dict:
    """The scenario fields that pin the design (the benchmark's frozen protocol)."""
    d = params.design
    out = {f"controller.oh1994.{k}": [float(x) for x in getattr(d, k)]
           for k in ("beta", "rho_const", "sat_a_min", "sat_a_max", "sat_b_min", "sat_b_max")}
    out["controller.oh1994.rho_quad"] = [[float(x) for x in row] for row in np.atleast_2d(d.rho_quad)]
    return out
