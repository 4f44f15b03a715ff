"""Controllers: the protocol every controller follows, and the built-in composition of parts.

A controller receives the time t (s) and the measured joint positions q_meas (rad), and returns
joint torques tau (N m). It never sees the simulator. The protocol (:class:`Controller`)::

    reset(t0, q_meas0) -> None           # optional: called once before the first step
    __call__(t, q_meas) -> tau           # every control period; shape (n,) in, (n,) out
    signal_names: tuple[str, ...]        # optional: named signals for the recording ...
    signals: np.ndarray                  # ... shape (len(signal_names), n), updated in place per call
    signal_info: dict[str, (str, str)]   # optional: name -> (description, unit)

A plain function ``f(t, q_meas) -> tau`` is a controller too.

The built-in controller, :class:`Composition`, is a desired path, a velocity estimator
(:mod:`vsc_robot.estimators`), a law (:mod:`vsc_robot.laws`) and the nominal model (Pinocchio).
Per control step k, in error coordinates e1 = q - theta_d, e2 = qdot - theta_d':

    estimator  (q_meas_k, theta_d_k, theta_d'_k, d_{k-1})    -> (e1_hat_k, e2_hat_k)
    law        (e1_hat_k, e2_hat_k)                         -> evaluation point p_k = (q_eval, v_eval)
    nominal    H0(q_eval), C0(q_eval, v_eval) v_eval + g0, g0  (Pinocchio's crba and rnea, or computeAllTerms
               for a small arm; g0 from the momentum matrix: :class:`vsc_robot.nominal.TermViews`)
    law        (theta_d''_k, e_hat_k, H0, C0 v + g0, g0)      -> tau_k (within the known limits), d_k

where d_k = -theta_d''_k + H0^-1 (tau_k - C0 v - g0) is the model input a model-based estimator
(the thesis' observer) holds over the next period. The path is tabulated at the control instants
before the run (theta_d, theta_d', theta_d'' of every t_k = k h), so any path costs the same.
The arithmetic runs in compiled kernels (:func:`step_pre`, :func:`step_post`) that dispatch on the
parts' kind codes; the loop (:mod:`vsc_robot.simulate`) calls them directly. Set
``NUMBA_DISABLE_JIT=1`` to run them as plain Python.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numba
import numpy as np

from vsc_robot import estimators, jit, laws
from vsc_robot.estimators import EstimatorPart
from vsc_robot.laws import LawPart
from vsc_robot.layout import rows
from vsc_robot.nominal import NominalModel, TermViews, forest_term_views, gravity_torque

#: Rows every composition exchanges between its parts each step (its "bus"), shape (len(BUS), n).
#: The first three are logged: the estimate and the commanded torque.
BUS = rows("Bus", "e1_hat", "e2_hat", "tau", "q_eval", "v_eval", "d_model")

#: Signals every composition logs besides its parts' own: name -> (description, unit).
ESTIMATE_INFO = {
    "e1_hat": ("estimated position error q_hat - theta_d", "rad"),
    "e2_hat": ("estimated velocity error qd_hat - theta_d'", "rad/s"),
}


@runtime_checkable
class Controller(Protocol):
    """What the loop needs of a controller (see the module docstring for the optional parts)."""

    def __call__(self, t: float, q_meas: np.ndarray) -> np.ndarray:
        """Torques tau, shape (n,), N m, for the measured positions q_meas, shape (n,), rad, at time t, s."""


@numba.njit(cache=True, nogil=True, inline="always")
def step_pre(k, q_meas, qd_true, ref, bus, est_kind, est_st, est_mat, law_kind, law_st, law_mat):
    """Estimator update and the law's evaluation point (left in bus rows q_eval, v_eval)."""
    theta_d = ref[k, 0]
    theta_d_dot = ref[k, 1]
    estimators.update(est_kind, k, est_st, est_mat, q_meas, qd_true, theta_d, theta_d_dot, bus[BUS.d_model],
                      bus[BUS.e1_hat], bus[BUS.e2_hat])
    laws.evaluation_point(law_kind, law_st, law_mat, theta_d, theta_d_dot, bus[BUS.e1_hat], bus[BUS.e2_hat],
                          bus[BUS.q_eval], bus[BUS.v_eval])


@numba.njit(cache=True, nogil=True, inline="always")
def step_post(k, ref, bus, law_kind, law_st, law_mat, h0, nle, ag_t, gravity, g0):
    """g0 from the momentum matrix (:func:`vsc_robot.nominal.gravity_torque`), then the law's torque (bus row
    tau) and model input (bus row d_model) from the nominal terms."""
    gravity_torque(ag_t, gravity, g0)
    laws.command(law_kind, k, law_st, law_mat, ref[k, 0], ref[k, 1], ref[k, 2], bus[BUS.e1_hat], bus[BUS.e2_hat],
                 h0, nle, g0, bus[BUS.tau], bus[BUS.d_model])


class Composition:
    """The built-in controller: path + estimator + law + nominal model (see the module docstring).

    Args:
        estimator: The velocity estimator part.
        law: The law part.
        nominal: Nominal model (nominal payload); its hot-loop views are created here.
        path: The desired path (``__call__(t)`` -> theta_d, theta_d', theta_d'').
        ref: The path tabulated at the control instants, shape (n_steps, 3, n).
        control_dt: Control period h, s.
        e_hat0: Initial estimate [e1_hat_1, e2_hat_1, e1_hat_2, ...], shape (2n,) (rad, rad/s).
    """

    def __init__(self, estimator: EstimatorPart, law: LawPart, nominal: NominalModel, path, ref: np.ndarray,
                 control_dt: float, e_hat0: np.ndarray):
        n = nominal.n_joints
        if ref.ndim != 3 or ref.shape[1:] != (3, n):
            raise ValueError(f"Composition: path table of shape {ref.shape}, expected (n_steps, 3, {n})")
        self.estimator = estimator
        self.law = law
        self.nominal = nominal
        self.path = path
        self.ref = ref
        self.control_dt = float(control_dt)
        self.n_joints = n
        self.e_hat0 = np.asarray(e_hat0, float).reshape(n, 2)
        self.bus = np.zeros((len(BUS), n))
        self.terms: TermViews = nominal.term_views()  # this run's own Pinocchio Data, refreshed per step
        self._zeros = np.zeros(n)
        self._entries = None  # step()'s compiled kernels, made on its first call
        self.reset()

    @property
    def reads_true_state(self) -> bool:
        """True if the estimator reads the plant's velocity (``true_velocity``: not realizable)."""
        return self.estimator.reads_true_state

    @property
    def signal_names(self) -> tuple[str, ...]:
        """Signals logged per step besides q, qd, q_meas and tau: the estimate, then the parts' own."""
        return ("e1_hat", "e2_hat", *self.law.signals, *self.estimator.signals)

    @property
    def signal_info(self) -> dict[str, tuple[str, str]]:
        """Signal name -> (description, unit)."""
        return {**ESTIMATE_INFO, **getattr(self.law.module, "SIGNAL_INFO", {}),
                **getattr(self.estimator.module, "SIGNAL_INFO", {})}

    @property
    def label(self) -> str:
        """Short description, e.g. ``"high_gain + oh1994"``."""
        return f"{self.estimator.kind} + {self.law.kind}"

    def reset(self, t0: float = 0.0, q_meas0: np.ndarray | None = None) -> None:
        """Back to the initial estimate (``e_hat0``); the parts' state is cleared.

        Args:
            t0: Start time, s (the path table starts at 0; only 0 is supported).
            q_meas0: Unused (the estimators read the first sample at step 0).
        """
        if t0 != 0.0:
            raise ValueError(f"Composition.reset: t0 = {t0:g} s; the path table starts at t = 0")
        self.bus[:] = 0.0
        self.estimator.reset(self.e_hat0[:, 0].copy(), self.e_hat0[:, 1].copy())
        self.law.reset()

    def step_index(self, t: float) -> int:
        """The control step k with t = k h (raises if t is not on the grid or beyond the path table)."""
        k = int(round(t / self.control_dt))
        if abs(k * self.control_dt - t) > 1e-9 * max(1.0, abs(t)) or not 0 <= k < len(self.ref):
            raise ValueError(f"Composition: t = {t:g} s is not a control instant k h (h = {self.control_dt:g} s, "
                             f"k < {len(self.ref)})")
        return k

    def step(self, k: int, q_meas: np.ndarray, qd_true: np.ndarray | None = None) -> np.ndarray:
        """One control step at t_k = k h; returns a view of the commanded torque (bus row tau).

        Args:
            k: Step index (steps must come in order from 0).
            q_meas: Measured positions, shape (n,), rad.
            qd_true: The plant's velocity, shape (n,), rad/s: read by ``true_velocity`` only.
        """
        est, law, bus, terms = self.estimator, self.law, self.bus, self.terms
        if qd_true is None:
            if est.reads_true_state:
                raise ValueError("Composition.step: the true_velocity estimator needs the plant's velocity")
            qd_true = self._zeros
        # The compiled entries are typed for C-contiguous float64 vectors: give them exactly that.
        q_meas = np.ascontiguousarray(q_meas, dtype=np.float64)
        qd_true = np.ascontiguousarray(qd_true, dtype=np.float64)
        k = int(k)
        if self._entries is None:  # compiled once, the kinds as literals (only this composition's parts)
            self._entries = (jit.compile_for(step_pre, k, q_meas, qd_true, self.ref, bus, est.code, est.st, est.mat,
                                             law.code, law.st, law.mat),
                             jit.compile_for(step_post, k, self.ref, bus, law.code, law.st, law.mat, terms.h0,
                                             terms.nle, terms.ag_t, terms.gravity, terms.g0))
        pre, post = self._entries
        pre(k, q_meas, qd_true, self.ref, bus, est.code, est.st, est.mat, law.code, law.st, law.mat)
        terms.refresh(bus[BUS.q_eval], bus[BUS.v_eval])
        post(k, self.ref, bus, law.code, law.st, law.mat, terms.h0, terms.nle, terms.ag_t, terms.gravity, terms.g0)
        return bus[BUS.tau]

    def __call__(self, t: float, q_meas: np.ndarray) -> np.ndarray:
        """The protocol form of :meth:`step` (t must be a control instant): tau, shape (n,), N m (a fresh array)."""
        return self.step(self.step_index(t), np.asarray(q_meas, float)).copy()

    @property
    def signals(self) -> np.ndarray:
        """The current values of :attr:`signal_names`, shape (len(signal_names), n) (a fresh array)."""
        law_lo = self.law.module.ROWS._fields.index(self.law.signals[0]) if self.law.signals else 0
        est_lo = self.estimator.module.ROWS._fields.index(self.estimator.signals[0]) if self.estimator.signals else 0
        return np.concatenate([self.bus[BUS.e1_hat:BUS.e2_hat + 1],
                               self.law.st[law_lo:law_lo + len(self.law.signals)],
                               self.estimator.st[est_lo:est_lo + len(self.estimator.signals)]])


class CompositionBatch:
    """R compositions of the same estimator and law kinds stepped in lockstep (a sweep's batch).

    Each run keeps its own parameters, state and path table (its Composition's); per step the loop
    (:func:`vsc_robot.simulate.simulate_batch`) refreshes the runs' nominal terms (:class:`NominalTerms`:
    one Pinocchio call per group of at most :data:`ARMS_PER_MODEL` arms, so the cost stays linear in R)
    and makes one kernel call for all runs, MuJoCo's step included. The arithmetic per run is the single
    composition's, so each run's torques are bit for bit those it would get alone (tested).

    Args:
        compositions: The runs' controllers (same n, control period, path-table length and part kinds).
    """

    def __init__(self, compositions: list[Composition]):
        if not compositions:
            raise ValueError("CompositionBatch: at least one composition")
        c0 = compositions[0]
        same = {(c.n_joints, c.control_dt, c.ref.shape, c.estimator.kind, c.law.kind, c.estimator.st.shape,
                 c.estimator.mat.shape, c.law.st.shape, c.law.mat.shape) for c in compositions}
        if len(same) > 1:
            raise ValueError("CompositionBatch: the runs differ in joint count, control period, horizon or part kinds")
        self.compositions = list(compositions)
        self.n_runs = len(compositions)
        self.n_joints = c0.n_joints
        self.control_dt = c0.control_dt
        self.est_code, self.law_code = c0.estimator.code, c0.law.code
        self.reads_true_state = c0.reads_true_state
        self.signal_names = c0.signal_names
        self.signal_info = c0.signal_info
        self.est_mat = np.stack([c.estimator.mat for c in compositions])
        self.law_mat = np.stack([c.law.mat for c in compositions])
        self.nominal_terms = NominalTerms(compositions)
        self.reset()

    def reset(self) -> None:
        """Every run back to its initial estimate."""
        for c in self.compositions:
            c.reset()
        self.est_mat[:] = np.stack([c.estimator.mat for c in self.compositions])
        self.law_mat[:] = np.stack([c.law.mat for c in self.compositions])



#: Arms per Pinocchio model in a batch: one call of each of Pinocchio's algorithms serves a group of this many
#: arms (the binding's ~0.3 us per call shared), and the groups keep the cost linear in the batch size (one model
#: of all R arms grows superlinearly: its dense (R n)^2 matrices; Panda, computeAllTerms, us per arm-step, one
#: call per step, measured on 2 cores: 3.2 at 8 arms, 3.4 at 32, 7.2 at 64; 2-link: 0.88 at 8 arms).
ARMS_PER_MODEL = 8


class NominalTerms:
    """The nominal terms of a batch's runs: H0, C0 v + g0 and g0 at each run's evaluation point.

    Runs are taken in groups of at most :data:`ARMS_PER_MODEL`; a group of several shares one Pinocchio model
    of its arms side by side (:func:`vsc_robot.nominal.forest_term_views`: block r of its joint-space terms
    is arm r's, bit for bit), a group of one uses its composition's own views. Per step the loop writes
    each run's evaluation point into ``q_eval[r]``, ``v_eval[r]``, calls every one of :attr:`calls`, which
    refreshes ``h0[r]`` (a column-major block, upper triangle valid), ``nle[r]`` and ``ag_t[r]``, and its
    kernel then writes ``g0[r]`` from ``ag_t[r]`` and ``gravity[r]``; nothing is allocated per step.

    Args:
        compositions: The batch's runs (same joint count and gravity).
    """

    def __init__(self, compositions: list[Composition]):
        n = compositions[0].n_joints
        self.h0, self.nle, self.g0, self.ag_t, self.gravity, self.q_eval, self.v_eval = [], [], [], [], [], [], []
        self.groups: list[TermViews] = []  # one per group of arms, in run order
        self.calls = []
        for lo in range(0, len(compositions), ARMS_PER_MODEL):
            group = compositions[lo:lo + ARMS_PER_MODEL]
            views = group[0].terms if len(group) == 1 else forest_term_views([c.nominal for c in group])
            self.groups.append(views)
            self.calls.extend(views.calls)
            for j in range(len(group)):
                a, b = j * n, (j + 1) * n
                self.h0.append(views.h0[a:b, a:b])
                self.nle.append(views.nle[a:b])
                self.g0.append(views.g0[a:b])
                self.ag_t.append(views.ag_t[a:b])
                self.gravity.append(views.gravity)
                self.q_eval.append(views.q[a:b])
                self.v_eval.append(views.v[a:b])
