"""The true plant: a MuJoCo arm with its real payload. The only module that imports ``mujoco``.

Like dm_control's ``Physics``, the plant owns the simulator state. The
controller never sees it: the simulation loop passes positions only, and the
true velocities are read for metrics and logging.
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np


class Plant:
    """A torque-driven MuJoCo arm.

    ``ctrl`` holds the commanded torque tau_cmd, shape (n,), N m. ``tau_applied``, shape (n,), N m, is
    a view of MuJoCo's ``actuator_force``: the torque the actuators applied during the last physics
    step, i.e. tau_cmd clamped to ``plant.torque_limit`` and, with ``actuator.time_constant`` T_i,
    lagged: T_i d(tau_i)/dt = clamp(tau_cmd_i) - tau_i, exact over each step, the step (t, t + h]
    applying the lag's value at t + h. After ``advance(k)`` it is the torque of the control period's
    last substep (equal to the clamped command without a lag); after ``reset`` it is 0.

    Args:
        xml: MJCF text (from :func:`vsc_robot.models.compose`).
    """

    def __init__(self, xml: str):
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        if self.model.nu != self.model.nv or self.model.nq != self.model.nv:
            raise ValueError(f"plant: expected one hinge and one motor per joint, got nq={self.model.nq}, "
                             f"nv={self.model.nv}, nu={self.model.nu}")
        self.n_joints = self.model.nv
        self.dt = float(self.model.opt.timestep)
        #: A disturbance block on this plant (:class:`vsc_robot.disturbance.TorquePulse`) or None; the stepper
        #: threads it between the physics steps.
        self.disturbance = None
        # Views into MuJoCo's buffers, so the hot loop does no attribute lookups.
        self.qpos = self.data.qpos
        self.qvel = self.data.qvel
        self.ctrl = self.data.ctrl
        self.tau_applied = self.data.actuator_force

    def reset(self, q0: np.ndarray, qd0: np.ndarray) -> None:
        """Sets the state (rad, rad/s) and time 0."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = q0
        self.data.qvel[:] = qd0
        mujoco.mj_forward(self.model, self.data)

    def step(self, tau: np.ndarray, n_substeps: int = 1) -> None:
        """Holds ``tau`` (N m, shape (n,)) for ``n_substeps`` physics steps (zero-order hold)."""
        self.ctrl[:] = tau
        mujoco.mj_step(self.model, self.data, n_substeps)

    def stepper(self, n_substeps: int = 1):
        """A callable doing ``n_substeps`` physics steps with the controls in ``ctrl`` (bound once, for the loop);
        with a :attr:`disturbance`, its pulse is applied over the control steps it covers."""
        step = functools.partial(mujoco.mj_step, self.model, self.data, n_substeps)
        if self.disturbance is None:
            return step
        return self.disturbance.wrap(step, self.data.qfrc_applied.reshape(1, self.n_joints), self.data,
                                     n_substeps * self.dt)

    def advance(self, n_substeps: int = 1) -> None:
        """``n_substeps`` physics steps with the controls already in ``ctrl``."""
        mujoco.mj_step(self.model, self.data, n_substeps)

    def c_step(self) -> tuple[int, int, int] | None:
        """(address of MuJoCo's C ``mj_step``, of this model, of this data), for a compiled loop (see :func:`c_step`);
        None with a :attr:`disturbance`: its block is threaded by :meth:`stepper`, so the loop steps from Python."""
        return None if self.disturbance is not None else c_step(self.model, self.data)

    def bare_step(self) -> None:
        """One ``mj_step`` with the current controls (benchmark baseline)."""
        mujoco.mj_step(self.model, self.data)

    # ----------------------------------------------------------- offline queries (not in the loop)
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """H(q), shape (n, n), kg m^2."""
        d = mujoco.MjData(self.model)
        d.qpos[:] = q
        mujoco.mj_forward(self.model, d)
        out = np.zeros((self.n_joints, self.n_joints))
        mujoco.mj_fullM(self.model, d, out) if _FULLM_NEW else mujoco.mj_fullM(self.model, out, d.qM)
        return out

    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """C(q, qd) qd + g(q), shape (n,), N m."""
        d = mujoco.MjData(self.model)
        d.qpos[:] = q
        d.qvel[:] = qd
        mujoco.mj_forward(self.model, d)
        return d.qfrc_bias.copy()

    def body_positions(self, q_traj: np.ndarray, bodies: list[str]) -> np.ndarray:
        """World positions of ``bodies`` along a joint trajectory.

        Args:
            q_traj: Joint angles, shape (T, n), rad.
            bodies: Body names.

        Returns:
            Positions, shape (T, len(bodies), 3), m.
        """
        m, d = self.model, mujoco.MjData(self.model)
        ids = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in bodies], dtype=np.intp)
        q_traj = np.ascontiguousarray(q_traj, dtype=float)
        every = np.empty((len(q_traj), m.nbody, 3))
        qpos, xpos, kinematics = d.qpos, d.xpos, mujoco.mj_kinematics
        for k in range(len(q_traj)):  # buffers bound once, whole-array copies: the loop is call overhead
            qpos[:] = q_traj[k]
            kinematics(m, d)
            every[k] = xpos
        return every[:, ids]

    def body_names(self) -> list[str]:
        """Names of all bodies but the world, in tree order."""
        return [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(1, self.model.nbody)]


class BatchPlant:
    """R plants in one MuJoCo model (from :func:`vsc_robot.models.compose_batch`), stepped together.

    Run r owns block r of n joints in qpos, qvel and ctrl; ``qpos``/``qvel``/``ctrl``/``tau_applied``
    are (R, n) views into MuJoCo's buffers (``tau_applied`` is ``actuator_force``, as in
    :class:`Plant`). One ``mj_step`` advances every run as its own model would (the trees are
    independent, each run keeps its own friction, armature, masses and actuator lags; tested bit for
    bit), for one Python call instead of R.

    Args:
        xml: MJCF text of the batch.
        n_runs: R.

    Raises:
        ValueError: the model is not R equal-sized, contact-free arms.
    """

    def __init__(self, xml: str, n_runs: int):
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        if m.nu != m.nv or m.nq != m.nv or m.nv % n_runs:
            raise ValueError(f"batch plant: expected {n_runs} arms with one hinge and one motor per joint, got "
                             f"nq={m.nq}, nv={m.nv}, nu={m.nu}")
        contacts_on = not (m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT)
        if contacts_on and np.any((m.geom_contype | m.geom_conaffinity) != 0):
            raise ValueError("batch plant: the arms have colliding geoms; runs in one model would touch")
        self.n_runs = n_runs
        self.n_joints = m.nv // n_runs
        self.dt = float(m.opt.timestep)
        self.disturbance = None  # as Plant.disturbance, for the R runs
        self.qpos = self.data.qpos.reshape(n_runs, self.n_joints)
        self.qvel = self.data.qvel.reshape(n_runs, self.n_joints)
        self.ctrl = self.data.ctrl.reshape(n_runs, self.n_joints)
        self.tau_applied = self.data.actuator_force.reshape(n_runs, self.n_joints)
        if not (np.shares_memory(self.qpos, self.data.qpos) and np.shares_memory(self.ctrl, self.data.ctrl)
                and np.shares_memory(self.tau_applied, self.data.actuator_force)):
            raise RuntimeError("batch plant: MuJoCo's buffers cannot be viewed as (R, n)")

    def reset(self, q0: np.ndarray, qd0: np.ndarray) -> None:
        """Sets every run's state, shape (R, n) each (rad, rad/s), and time 0."""
        mujoco.mj_resetData(self.model, self.data)
        self.qpos[:] = q0
        self.qvel[:] = qd0
        mujoco.mj_forward(self.model, self.data)

    def stepper(self, n_substeps: int = 1):
        """A callable doing ``n_substeps`` physics steps with the controls in ``ctrl`` (bound once, for the loop),
        threading the runs' :attr:`disturbance` as :meth:`Plant.stepper` does."""
        step = functools.partial(mujoco.mj_step, self.model, self.data, n_substeps)
        if self.disturbance is None:
            return step
        return self.disturbance.wrap(step, self.data.qfrc_applied.reshape(self.n_runs, self.n_joints), self.data,
                                     n_substeps * self.dt)

    def advance(self, n_substeps: int = 1) -> None:
        """``n_substeps`` physics steps with the controls already in ``ctrl``."""
        mujoco.mj_step(self.model, self.data, n_substeps)

    def c_step(self) -> tuple[int, int, int] | None:
        """(address of MuJoCo's C ``mj_step``, of this model, of this data), for a compiled loop (see :func:`c_step`);
        None with a :attr:`disturbance`: its block is threaded by :meth:`stepper`, so the loop steps from Python."""
        return None if self.disturbance is not None else c_step(self.model, self.data)

    def simulator_warnings(self) -> str:
        """MuJoCo's instability warnings raised so far ("" if none); any means the batch was reset."""
        bad = [w for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                           mujoco.mjtWarning.mjWARN_BADQACC) if self.data.warning[int(w)].number]
        return ", ".join(w.name for w in bad)


@functools.cache
def _c_mj_step() -> int:
    """Address of ``mj_step`` in the libmujoco the bindings loaded (0 if it cannot be found)."""
    import ctypes
    import glob
    import os

    folder = os.path.dirname(mujoco.__file__)
    for path in sorted(glob.glob(os.path.join(folder, "libmujoco.so*")) + glob.glob(os.path.join(folder, "libmujoco*.dylib"))):
        if "filament" in os.path.basename(path):
            continue
        try:  # RTLD_NOLOAD: the copy already loaded (its error handler is the bindings'), never a second one
            lib = ctypes.CDLL(path, mode=getattr(os, "RTLD_NOLOAD", 0) | getattr(os, "RTLD_LAZY", 1))
            return int(ctypes.cast(lib.mj_step, ctypes.c_void_p).value or 0)
        except (OSError, AttributeError):
            continue
    return 0


def c_step(model, data) -> tuple[int, int, int] | None:
    """(address of MuJoCo's C ``mj_step``, ``model``, ``data``), or None where the library cannot be found.

    The compiled loop (:mod:`vsc_robot.simulate`) calls ``mj_step(m, d)`` through these addresses: the same
    C function the bindings call, without a Python call per step (~0.1-0.2 us saved). The caller keeps
    ``model`` and ``data`` alive. MuJoCo's fatal errors (``mju_error``: out of arena memory, which a
    contact-free arm does not reach) would abort the process there instead of raising; its warnings
    (unstable state) are recorded in ``data.warning`` as with the bindings.
    """
    fn = _c_mj_step()
    if not fn:
        return None
    return fn, int(model._address), int(data._address)


def _fullm_takes_data() -> bool:
    # mujoco >= 4: mj_fullM(model, data, dst); mujoco 3: mj_fullM(model, dst, M).
    return int(mujoco.__version__.split(".")[0]) >= 4


_FULLM_NEW = _fullm_takes_data()


def bare_step_cost_us(xml: str, n_steps: int = 20000) -> float:
    """Microseconds per bare ``mj_step`` on ``xml`` from Python (benchmark baseline)."""
    import time

    p = Plant(xml)
    p.reset(np.zeros(p.n_joints), np.zeros(p.n_joints))
    for _ in range(200):
        mujoco.mj_step(p.model, p.data)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        mujoco.mj_step(p.model, p.data)
    return (time.perf_counter() - t0) / n_steps * 1e6
