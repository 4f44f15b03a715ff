"""The controller node: position-only, globally bounded sliding-mode tracking (thesis Ch. 4).

Inputs: time t (s) and measured joint positions q_meas (rad). Output: joint
torques tau (N m). It never sees the simulator: velocities come from the
high-gain observer alone.

Per control step, with e1 = q_meas - theta_d(t) and the observer estimate
(e1_hat, e2_hat), the law (4.19)-(4.20) in the thesis' simulated form is

    sigma_i = m_i e1_hat_i + e2_hat_i
    u_i     = theta_d''_i - sat[Sa_min_i, Sa_max_i](m_i e2_hat_i + F01_i(p))
              - F02_i(p) - sat[Sb_min_i, Sb_max_i](rho_i + beta_i) * s(sigma_i)
    tau     = H0(p) u

where s = sgn (discontinuous) or s(x) = sat(x / mu) (boundary layer),
rho_i = c_i + sum_{j<=k} a_ijk |qd_j qd_k| with qd = theta_d' + e2_hat, and
F01 = -H0^-1 C0 qd, F02 = -H0^-1 g0 are the nominal velocity and gravity
terms. ``p`` is the point where the nominal functions are evaluated: the
estimate projected radially onto Omega_s (|e1| <= c_z, |sigma| <= c_s), which
makes F0 globally bounded during the observer's peaking (``projection="none"``
evaluates at the raw estimate). With actuator limits L (not in the thesis) the
command is clamped, tau_i = sat[-L_i, L_i]([H0 u]_i), and the observer is fed the
clamped torque: G0 tau instead of u.

Implementation: one Pinocchio pass per step (``computeAllTerms``) gives H0(p),
C0 v_p + g0 and g0 at the evaluation point; with a Cholesky factorization of
H0, F01 = -H0^-1 (C0 v_p) and F02 = -H0^-1 g0. With w = theta_d'' - sat_a -
sat_b s(sigma) one has u = w - F02 and tau = H0 u = H0 w + g0. The observer's
drift is d = -theta_d'' + F0(p) + G0(p) tau = -theta_d'' + F01 + w. The
arithmetic around the Pinocchio call runs in two small numba kernels
(``_pre``, ``_post``) over one preallocated workspace: per-step Python
overhead is what limits a closed loop at 10 kHz. Set ``NUMBA_DISABLE_JIT=1``
to run them as plain Python. The desired path is evaluated inside ``_pre``
from the cosine path's parameters (the only path family the schema offers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from vsc_robot.nominal import NominalModel
from vsc_robot.observer import discretize, stacked_update_matrix
from vsc_robot.paths import CosinePath

# Rows of the per-step signal buffer the simulation loop logs (one copy per step).
SIGNALS = ("theta_d", "theta_d_dot", "theta_d_ddot", "e1_hat", "e2_hat", "sigma_hat", "u", "tau",
           "sat_a", "sat_b", "e1_meas")


@dataclass(frozen=True)
class Ch4Design:
    """Design numbers of the Chapter 4 law (per joint unless stated).

    Attributes:
        surface_slope: m_i, shape (n,), 1/s.
        beta: beta_i, shape (n,).
        rho_const: c_i, shape (n,).
        rho_quad: a_ijk, shape (n, n(n+1)/2), over pairs j <= k in row-major order.
        sat_a_min: Sa_min, shape (n,).
        sat_a_max: Sa_max, shape (n,).
        sat_b_min: Sb_min, shape (n,).
        sat_b_max: Sb_max, shape (n,).
        projection_cs: Omega_s bound on sigma.
        projection_cz: Omega_s bound on e1.
        region_norm: ``"componentwise"`` (max-norm) or ``"euclidean"``.
        projection: ``"radial"`` or ``"none"``.
    """

    surface_slope: np.ndarray
    beta: np.ndarray
    rho_const: np.ndarray
    rho_quad: np.ndarray
    sat_a_min: np.ndarray
    sat_a_max: np.ndarray
    sat_b_min: np.ndarray
    sat_b_max: np.ndarray
    projection_cs: float = 1.2
    projection_cz: float = 0.5
    region_norm: str = "componentwise"
    projection: str = "radial"


# One workspace of shape (_NROWS_FIXED + n, n) holds state, signals, parameters and scratch, so each
# kernel takes few arguments (numba's dispatch costs ~0.1 us per array argument, per step).
# Rows 0-4 are the observer's stacked input z.
_E1H, _E2H, _E1P, _DP, _E1N = 0, 1, 2, 3, 4
_SIG0 = 5  # signal rows _SIG0 .. _SIG0 + len(SIGNALS) - 1, in SIGNALS order
_QP, _VP, _W, _T1, _T2, _FLAG = 16, 17, 18, 19, 20, 21
_PAR0 = 22  # _NPAR per-joint parameter rows (indices below)
_M, _BETA, _RHO_C, _SA_LO, _SA_HI, _SB_LO, _SB_HI, _Q0, _C0, _C1, _C2, _TAU_MAX = range(12)
_NPAR = 12
_SC0 = 34  # 7 scalar parameters, one per row in column 0 (indices below)
_OMEGA, _CS, _CZ, _NORM2, _PROJ, _SAT, _MU = range(7)
_CH0 = 41  # scratch: F01, F02, then the Cholesky factor of H0 (n rows)
_NROWS_FIXED = 43


@numba.njit(cache=True, nogil=True)
def _pre(t, q_meas, ws, k_obs):
    """Path, observer update and projection; leaves the evaluation point in rows _QP, _VP."""
    n = ws.shape[1]
    par = ws[_PAR0:_PAR0 + _NPAR]
    sc = ws[_SC0:_SC0 + 7, 0]
    c = math.cos(sc[_OMEGA] * t)
    s = math.sin(sc[_OMEGA] * t)
    for i in range(n):
        th_d = par[_Q0, i] + par[_C0, i] * (1.0 - c)
        ws[_SIG0, i] = th_d
        ws[_SIG0 + 1, i] = par[_C1, i] * s
        ws[_SIG0 + 2, i] = par[_C2, i] * c
        ws[_E1N, i] = q_meas[i] - th_d
    if ws[_FLAG, 0] > 0.0:
        # [e1_hat; e2_hat]+ = K @ z over the five stacked rows (exact FOH/ZOH discretization).
        for r in range(2 * n):
            acc = 0.0
            for row in range(5):
                for j in range(n):
                    acc += k_obs[r, row * n + j] * ws[row, j]
            ws[_T1 + r // n, r % n] = acc
        for i in range(n):
            ws[_E1H, i] = ws[_T1, i]
            ws[_E2H, i] = ws[_T2, i]
    ws[_FLAG, 0] = 1.0
    for i in range(n):
        ws[_E1P, i] = ws[_E1N, i]
        ws[_SIG0 + 10, i] = ws[_E1N, i]
    # Evaluation point of the nominal functions: radial projection onto Omega_s.
    scale1 = 1.0
    scale2 = 1.0
    if sc[_PROJ] > 0.0:
        n1 = 0.0
        for i in range(n):
            x = ws[_E1H, i]
            n1 = n1 + x * x if sc[_NORM2] > 0.0 else max(n1, abs(x))
        if sc[_NORM2] > 0.0:
            n1 = math.sqrt(n1)
        if n1 > sc[_CZ]:
            scale1 = sc[_CZ] / n1
        ns = 0.0
        for i in range(n):
            x = par[_M, i] * ws[_E1H, i] * scale1 + ws[_E2H, i]
            ns = ns + x * x if sc[_NORM2] > 0.0 else max(ns, abs(x))
        if sc[_NORM2] > 0.0:
            ns = math.sqrt(ns)
        if ns > sc[_CS]:
            scale2 = sc[_CS] / ns
    for i in range(n):
        p1 = ws[_E1H, i] * scale1
        p2 = (par[_M, i] * p1 + ws[_E2H, i]) * scale2 - par[_M, i] * p1
        ws[_QP, i] = ws[_SIG0, i] + p1
        ws[_VP, i] = ws[_SIG0 + 1, i] + p2


@numba.njit(cache=True, nogil=True)
def _chol_solve(chol, b, out):
    """Solves L L^T x = b for x into ``out`` (L lower-triangular in the first n rows of ``chol``)."""
    n = b.shape[0]
    for i in range(n):
        acc = b[i]
        for j in range(i):
            acc -= chol[i, j] * out[j]
        out[i] = acc / chol[i, i]
    for i in range(n - 1, -1, -1):
        acc = out[i]
        for j in range(i + 1, n):
            acc -= chol[j, i] * out[j]
        out[i] = acc / chol[i, i]


@numba.njit(cache=True, nogil=True)
def _post(ws, rho_quad, h0, nle, g0):
    """The saturated law from H0, C0 v + g0, g0 at the evaluation point.

    Leaves tau in its signal row, the observer drift in row _DP, the other signals filled.
    """
    n = ws.shape[1]
    par = ws[_PAR0:_PAR0 + _NPAR]
    sc = ws[_SC0:_SC0 + 7, 0]
    f01 = ws[_CH0]
    f02 = ws[_CH0 + 1]
    chol = ws[_CH0 + 2:_CH0 + 2 + n]
    # Cholesky of H0 (upper triangle as Pinocchio fills it) into the lower triangle of chol.
    for i in range(n):
        for j in range(i + 1):
            acc = h0[j, i]
            for k in range(j):
                acc -= chol[i, k] * chol[j, k]
            chol[i, j] = math.sqrt(acc) if i == j else acc / chol[j, j]
    for i in range(n):
        ws[_T2, i] = g0[i] - nle[i]  # -C0 v
    _chol_solve(chol, ws[_T2], f01)
    for i in range(n):
        ws[_T2, i] = -g0[i]
    _chol_solve(chol, ws[_T2], f02)
    for i in range(n):
        ws[_T1, i] = ws[_SIG0 + 1, i] + ws[_E2H, i]  # qd_hat
    for i in range(n):
        m = par[_M, i]
        e1h = ws[_E1H, i]
        e2h = ws[_E2H, i]
        sigma = m * e1h + e2h
        a_raw = m * e2h + f01[i]
        a = min(max(a_raw, par[_SA_LO, i]), par[_SA_HI, i])
        rho = par[_RHO_C, i]
        p = 0
        for j in range(n):  # pairs j <= k in row-major order, as np.triu_indices
            for k in range(j, n):
                rho += rho_quad[i, p] * abs(ws[_T1, j] * ws[_T1, k])
                p += 1
        b_raw = rho + par[_BETA, i]
        b = min(max(b_raw, par[_SB_LO, i]), par[_SB_HI, i])
        if sc[_SAT] > 0.0:
            sw = min(max(sigma / sc[_MU], -1.0), 1.0)
        else:
            sw = 1.0 if sigma > 0.0 else (-1.0 if sigma < 0.0 else 0.0)
        th_dd = ws[_SIG0 + 2, i]
        w = th_dd - a - b * sw
        ws[_W, i] = w
        ws[_DP, i] = -th_dd + f01[i] + w
        ws[_SIG0 + 3, i] = e1h
        ws[_SIG0 + 4, i] = e2h
        ws[_SIG0 + 5, i] = sigma
        ws[_SIG0 + 6, i] = w - f02[i]
        ws[_SIG0 + 8, i] = 1.0 if a != a_raw else 0.0
        ws[_SIG0 + 9, i] = 1.0 if b != b_raw else 0.0
    # tau = H0 u = H0 w + g0 (H0 symmetric: its upper triangle read both ways), within the actuator limits.
    clamped = False
    for i in range(n):
        acc = g0[i]
        for j in range(n):
            acc += (h0[i, j] if i <= j else h0[j, i]) * ws[_W, j]
        lim = par[_TAU_MAX, i]
        if acc > lim:
            acc, clamped = lim, True
        elif acc < -lim:
            acc, clamped = -lim, True
        ws[_SIG0 + 7, i] = acc
    if clamped:
        # The observer's drift with the torque actually applied: -theta_d'' + F01 + F02 + H0^-1 tau.
        _chol_solve(chol, ws[_SIG0 + 7], ws[_T2])
        for i in range(n):
            ws[_DP, i] = -ws[_SIG0 + 2, i] + f01[i] + f02[i] + ws[_T2, i]


class SlidingModeController:
    """Output-feedback sliding-mode tracking controller (see the module docstring for the law).

    Args:
        nominal: Nominal model (nominal payload).
        path: Desired path theta_d(t).
        design: Gains and saturation levels.
        eps: Observer parameter, s.
        alpha1: Observer gain alpha1.
        alpha2: Observer gain alpha2.
        control_dt: Control period h, s; ``__call__`` is expected every h.
        switching: ``"sgn"`` or ``"sat"``.
        mu: Boundary-layer width for ``"sat"``, rad/s.
        torque_limit: Actuator limits L_i, shape (n,), N m; None = unlimited.
    """

    def __init__(self, nominal: NominalModel, path: CosinePath, design: Ch4Design, *, eps: float,
                 alpha1: float = 2.0, alpha2: float = 1.0, control_dt: float, switching: str = "sgn",
                 mu: float = 0.05, torque_limit: np.ndarray | None = None):
        n = nominal.n_joints
        if path.n_joints != n:
            raise ValueError(f"path has {path.n_joints} joints, nominal model {n}")
        self.n_joints = n
        self.path = path
        self.design = design
        self.eps = eps
        self.control_dt = control_dt
        self.switching = switching
        self.mu = mu
        self._all_terms, self._h0, self._nle, self._g0 = nominal.all_terms_views()
        self._k_obs = stacked_update_matrix(discretize(eps, alpha1, alpha2, control_dt), n)
        a, w = path.amplitude, path.omega
        self._par = np.stack([design.surface_slope, design.beta, design.rho_const, design.sat_a_min,
                              design.sat_a_max, design.sat_b_min, design.sat_b_max, path.q0, a, a * w,
                              a * w * w, np.full(n, np.inf) if torque_limit is None else torque_limit]).astype(float)
        self._sc = np.array([w, design.projection_cs, design.projection_cz,
                             1.0 if design.region_norm == "euclidean" else 0.0,
                             1.0 if design.projection == "radial" else 0.0,
                             1.0 if switching == "sat" else 0.0, mu])
        self._rho_quad = np.ascontiguousarray(design.rho_quad, dtype=float).reshape(n, -1)
        self._ws = np.zeros((_NROWS_FIXED + n, n))
        ws = self._ws
        # Row views created once: the hot loop only indexes attributes.
        self.signals = ws[_SIG0:_SIG0 + len(SIGNALS)]
        self._q_p, self._v_p = ws[_QP], ws[_VP]
        self._tau_row = ws[_SIG0 + 7]
        self.reset(np.zeros(2 * n))

    def reset(self, e_hat0: np.ndarray) -> None:
        """Sets the observer's initial estimate.

        Args:
            e_hat0: [e1_hat_1, e2_hat_1, e1_hat_2, ...], shape (2n,), rad and rad/s.
        """
        self._reset_workspace(self._ws, e_hat0)

    def _reset_workspace(self, ws: np.ndarray, e_hat0: np.ndarray) -> None:
        e_hat0 = np.asarray(e_hat0, float).reshape(self.n_joints, 2)
        ws[:] = 0.0
        ws[_PAR0:_PAR0 + _NPAR] = self._par
        ws[_SC0:_SC0 + 7, 0] = self._sc
        ws[_E1H] = e_hat0[:, 0]
        ws[_E2H] = e_hat0[:, 1]

    def __call__(self, t: float, q_meas: np.ndarray) -> np.ndarray:
        """One control step.

        Args:
            t: Time, s.
            q_meas: Measured joint positions, shape (n,), rad.

        Returns:
            tau, shape (n,), N m (a fresh array).
        """
        ws = self._ws
        _pre(t, q_meas, ws, self._k_obs)
        self._all_terms(self._q_p, self._v_p)
        _post(ws, self._rho_quad, self._h0, self._nle, self._g0)
        return self._tau_row.copy()


@numba.njit(cache=True, nogil=True)
def _pre_batch(t, q_meas, ws, k_obs, q_p, v_p, active):
    """_pre for every active run; gathers the evaluation points into the stacked q_p, v_p (R n,)."""
    n = q_meas.shape[1]
    for r in range(q_meas.shape[0]):
        if active[r]:
            _pre(t, q_meas[r], ws[r], k_obs[r])
            for i in range(n):
                q_p[r * n + i] = ws[r, _QP, i]
                v_p[r * n + i] = ws[r, _VP, i]


@numba.njit(cache=True, nogil=True)
def _post_batch(ws, rho_quad, h0, nle, g0, active):
    """_post for every active run, on the diagonal blocks of the forest's H0, C0 v + g0, g0."""
    n = ws.shape[2]
    for r in range(ws.shape[0]):
        if active[r]:
            a, b = r * n, (r + 1) * n
            _post(ws[r], rho_quad[r], h0[a:b, a:b], nle[a:b], g0[a:b])


class SlidingModeBatch:
    """R sliding-mode controllers stepped in lockstep (a sweep's runs that share n and control_dt).

    Each run keeps its own law, design, observer and path (those of its SlidingModeController);
    per step the batch makes one Pinocchio pass over a forest of the R nominal models
    (:func:`vsc_robot.nominal.forest_all_terms_views`) and two kernel calls for all runs. The
    arithmetic per run is the single controller's, so each run's torques are bit for bit those
    it would get alone (tested).

    Args:
        controllers: The runs' controllers (same n and control_dt).
        nominals: Their nominal models, in the same order.
    """

    def __init__(self, controllers: list[SlidingModeController], nominals: list[NominalModel]):
        from vsc_robot.nominal import forest_all_terms_views

        if not controllers or len(controllers) != len(nominals):
            raise ValueError("SlidingModeBatch: one nominal model per controller, at least one")
        n = controllers[0].n_joints
        dts = {c.control_dt for c in controllers}
        if any(c.n_joints != n for c in controllers) or len(dts) > 1:
            raise ValueError("SlidingModeBatch: the controllers differ in joint count or control_dt")
        self.controllers = list(controllers)
        self.n_runs = len(controllers)
        self.n_joints = n
        self.control_dt = controllers[0].control_dt
        self._all_terms, self._h0, self._nle, self._g0 = forest_all_terms_views(nominals)
        self._k_obs = np.stack([c._k_obs for c in controllers])
        self._rho_quad = np.stack([c._rho_quad for c in controllers])
        self._ws = np.zeros((self.n_runs, _NROWS_FIXED + n, n))
        self._pv = np.zeros((2, self.n_runs * n))  # stacked evaluation points (q_p; v_p)
        self.active = np.ones(self.n_runs, dtype=np.bool_)
        self.signals = self._ws[:, _SIG0:_SIG0 + len(SIGNALS)]  # (R, len(SIGNALS), n) view
        self.reset(np.zeros((self.n_runs, 2 * n)))

    def reset(self, e_hat0: np.ndarray) -> None:
        """Sets every run's initial estimate (shape (R, 2n), as SlidingModeController.reset) and activates all."""
        for r, c in enumerate(self.controllers):
            c._reset_workspace(self._ws[r], e_hat0[r])
        self._pv[:] = 0.0
        self.active[:] = True

    def step(self, t: float, q_meas: np.ndarray) -> None:
        """One control step of every active run; the torques land in ``signals[:, 7]``.

        Args:
            t: Time, s.
            q_meas: Measured positions, shape (R, n), rad.
        """
        ws, pv, active = self._ws, self._pv, self.active
        _pre_batch(t, q_meas, ws, self._k_obs, pv[0], pv[1], active)
        self._all_terms(pv[0], pv[1])
        _post_batch(ws, self._rho_quad, self._h0, self._nle, self._g0, active)

    def __call__(self, t: float, q_meas: np.ndarray) -> np.ndarray:
        """:meth:`step`, returning the torques, shape (R, n), N m (a fresh array; 0 for inactive runs)."""
        self.step(t, q_meas)
        return np.where(self.active[:, None], self.signals[:, 7], 0.0)
