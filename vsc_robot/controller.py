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
evaluates at the raw estimate).

Implementation: with w = theta_d'' - sat_a - sat_b s(sigma) one has
u = w - F02 and tau = H0 w + g0 = RNEA(p, 0, w), F01 = ABA(p, v_p, g0(p)),
F02 = ABA(p, 0, 0): three Pinocchio passes per step and no linear solve. The
observer's drift is d = -theta_d'' + F0(p) + G0(p) tau = -theta_d'' + F01 + w.
"""

from __future__ import annotations

from dataclasses import dataclass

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

    def rho(self, qd: np.ndarray) -> np.ndarray:
        """rho_i(qd) for velocities of shape (..., n)."""
        n = qd.shape[-1]
        j, k = np.triu_indices(n)
        return self.rho_const + np.abs(qd[..., j] * qd[..., k]) @ self.rho_quad.T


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
    """

    def __init__(self, nominal: NominalModel, path: CosinePath, design: Ch4Design, *, eps: float,
                 alpha1: float = 2.0, alpha2: float = 1.0, control_dt: float, switching: str = "sgn",
                 mu: float = 0.05):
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
        self._fd, self._id = nominal.fast_calls()
        self._grav = nominal.gravity
        self._obs_k = stacked_update_matrix(discretize(eps, alpha1, alpha2, control_dt), n)
        self._obs_z = np.zeros((5, n))  # rows: e1_hat, e2_hat, e1_prev, d_prev, e1_now
        self._obs_out = np.zeros(2 * n)
        self.signals = np.zeros((len(SIGNALS), n))
        self._pair_j, self._pair_k = np.triu_indices(n)
        self._zero = np.zeros(n)
        self._ones = np.ones(n)
        self._started = False
        self._inv_norm = np.inf if design.region_norm == "componentwise" else 2

    def reset(self, e_hat0: np.ndarray) -> None:
        """Sets the observer's initial estimate.

        Args:
            e_hat0: [e1_hat_1, e2_hat_1, e1_hat_2, ...], shape (2n,), rad and rad/s.
        """
        e_hat0 = np.asarray(e_hat0, float).reshape(self.n_joints, 2)
        self._obs_z[:] = 0.0
        self._obs_z[0] = e_hat0[:, 0]
        self._obs_z[1] = e_hat0[:, 1]
        self.signals[:] = 0.0
        self._started = False

    def _project(self, e1: np.ndarray, e2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Radial projection of (e1_hat, e2_hat) onto Omega_s."""
        d = self.design
        m = d.surface_slope
        if self._inv_norm == np.inf:
            n1 = np.max(np.abs(e1))
        else:
            n1 = np.sqrt(np.dot(e1, e1))
        if n1 > d.projection_cz:
            e1 = e1 * (d.projection_cz / n1)
        sig = m * e1 + e2
        ns = np.max(np.abs(sig)) if self._inv_norm == np.inf else np.sqrt(np.dot(sig, sig))
        if ns > d.projection_cs:
            return e1, sig * (d.projection_cs / ns) - m * e1
        return e1, e2

    def __call__(self, t: float, q_meas: np.ndarray) -> np.ndarray:
        """One control step.

        Args:
            t: Time, s.
            q_meas: Measured joint positions, shape (n,), rad.

        Returns:
            tau, shape (n,), N m (a fresh array).
        """
        d = self.design
        sig = self.signals
        z = self._obs_z
        self.path.eval_into(t, sig[0:3])
        th_d, th_d_dot, th_d_ddot = sig[0], sig[1], sig[2]
        np.subtract(q_meas, th_d, out=z[4])
        if self._started:
            np.dot(self._obs_k, z.reshape(-1), out=self._obs_out)
            z[0:2] = self._obs_out.reshape(2, self.n_joints)
        self._started = True
        e1_hat, e2_hat = z[0], z[1]
        z[2] = z[4]
        sig[10] = z[4]

        if d.projection == "radial":
            p1, p2 = self._project(e1_hat, e2_hat)
        else:
            p1, p2 = e1_hat, e2_hat
        q_p = th_d + p1
        v_p = th_d_dot + p2
        f02 = self._fd(q_p, self._zero, self._zero).copy()
        g0 = self._grav(q_p)
        f01 = self._fd(q_p, v_p, g0)

        m = d.surface_slope
        sigma = m * e1_hat + e2_hat
        a_raw = m * e2_hat + f01
        a = np.clip(a_raw, d.sat_a_min, d.sat_a_max)
        qd_hat = th_d_dot + e2_hat
        rho = d.rho_const + d.rho_quad @ np.abs(qd_hat[self._pair_j] * qd_hat[self._pair_k])
        b_raw = rho + d.beta
        b = np.clip(b_raw, d.sat_b_min, d.sat_b_max)
        if self.switching == "sgn":
            s = np.sign(sigma)
        else:
            s = np.clip(sigma / self.mu, -1.0, 1.0)
        w = th_d_ddot - a - b * s
        tau = self._id(q_p, self._zero, w)
        # Observer drift held over the next period: -theta_d'' + F0 + G0 tau = -theta_d'' + F01 + w.
        np.add(f01, w, out=z[3])
        z[3] -= th_d_ddot
        sig[3] = e1_hat
        sig[4] = e2_hat
        sig[5] = sigma
        np.subtract(w, f02, out=sig[6])
        sig[7] = tau
        sig[8] = a != a_raw
        sig[9] = b != b_raw
        return tau
