"""MJCF composition with dm_control's ``mjcf``: one source file, one payload per model.

The plant (MuJoCo, true payload) and the nominal model (Pinocchio, nominal
payload) are both built from the XML this module returns, so they describe the
same arm and differ only where a scenario says they do.

Conventions every arm model in ``assets/mjcf`` follows: one hinge joint per
degree of freedom, one ``motor`` per joint, and a jointless body named
``payload`` at the tool frame whose inertial mass is the payload.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # headless: dm_control must not try glfw

from dm_control import mjcf  # noqa: E402

from vsc_robot.errors import ScenarioError  # noqa: E402

from vsc_robot.shipped import MJCF_DIR  # noqa: E402  (the checkout's assets/mjcf or the installed package data)


def model_path(model: str) -> Path:
    """Resolves ``plant.model``: a name (``two_link``) inside ``assets/mjcf/`` only, or a path to an MJCF file.

    A value with a directory part or ending in ``.xml`` is a path (relative to the working directory); any
    other value is a name, which may not leave ``assets/mjcf/``. The file must be well-formed XML with a
    ``<mujoco>`` root; anything else is a ScenarioError naming ``plant.model``.
    """
    p = Path(model)
    if len(p.parts) > 1 or p.suffix == ".xml":
        if not p.is_file():
            raise ScenarioError(f"plant.model: {model!r}: " + ("is a directory, not an MJCF file" if p.is_dir()
                                                               else "no such file"))
        return _checked_mjcf(p, model)
    if not MJCF_DIR.is_dir():
        raise ScenarioError(f"plant.model: the model folder {MJCF_DIR} is missing; vsc-robot runs from a checkout "
                            "(pip install -e .)")
    cand = MJCF_DIR / f"{model}.xml"
    if model and not model.startswith(".") and cand.is_file() and cand.resolve().parent == MJCF_DIR.resolve():
        return _checked_mjcf(cand, model)
    known = sorted(f.stem for f in MJCF_DIR.glob("*.xml"))
    raise ScenarioError(f"plant.model: unknown model {model!r} (available: {', '.join(known)}; or give a path "
                        "to an .xml file)")


def _checked_mjcf(path: Path, model: str) -> Path:
    try:
        st = path.stat()
    except OSError as exc:
        raise ScenarioError(f"plant.model: {model!r}: cannot read: {exc.strerror or exc}") from None
    problem = _mjcf_problem(str(path), st.st_mtime_ns, st.st_size)
    if problem:
        raise ScenarioError(f"plant.model: {model!r}: {problem}")
    return path


@functools.lru_cache(maxsize=64)
def _mjcf_problem(path: str, mtime_ns: int, size: int) -> str:
    """Why ``path`` is not a usable MJCF file ("" if it is one); cached per file version."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        return f"not well-formed XML ({exc})"
    except (OSError, UnicodeDecodeError) as exc:
        return f"cannot read: {exc}"
    if root.tag != "mujoco":
        return f"not an MJCF model (root element <{root.tag}>, expected <mujoco>)"
    try:  # dm_control's schema, then MuJoCo's compiler: what the plant will do with it
        mjcf.Physics.from_mjcf_model(mjcf.from_path(path))
    except Exception as exc:  # noqa: BLE001 - both report a bad model through several exception types
        detail = "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())
        return f"not a valid MJCF model ({type(exc).__name__}: {detail})"
    return ""


def thesis_link2_inertia(m2: float, lc2_link: float, l2: float, payload: float) -> float:
    """Link 2's own inertia about its COM that makes link 2 + payload match the thesis.

    The thesis approximates the combined inertia about the combined COM by
    (m2 + m_l) l2^2 / 12. With a point payload at the tip, link 2's own inertia
    must then be that value minus the parallel-axis terms of both parts.

    Args:
        m2: Link 2 mass, kg.
        lc2_link: Link 2's own COM distance from joint 2, m.
        l2: Link 2 length (payload position), m.
        payload: Payload mass, kg.

    Returns:
        Inertia about link 2's COM, kg m^2.
    """
    mt = m2 + payload
    lc = (m2 * lc2_link + payload * l2) / mt
    value = mt * l2 ** 2 / 12 - m2 * (lc - lc2_link) ** 2 - payload * (l2 - lc) ** 2
    if value <= 0:
        raise ScenarioError(f"plant.inertia: 'thesis' inertia is not physical for payload {payload} kg")
    return value


PerJoint = float | tuple[float, ...]  # one value for every joint, or one per joint


@functools.lru_cache(maxsize=64)  # a sweep builds the same nominal (and plant) model for many runs
def compose(model: str = "two_link", payload: float = 0.0, *, inertia: str = "exact", gravity: float = 9.81,
            physics_dt: float = 1e-4, joint_damping: PerJoint = 0.0, torque_limit: tuple[float, ...] = (),
            coulomb_friction: PerJoint = 0.0, armature: PerJoint = 0.0, link_mass_error: PerJoint = 0.0,
            actuator_time_constant: PerJoint = 0.0) -> str:
    """Returns the MJCF text of ``model`` carrying ``payload`` (see :func:`compose_root` for the arguments).

    Returns:
        Full-precision MJCF XML (dm_control writes 17 significant digits).
    """
    return compose_root(model, payload, inertia=inertia, gravity=gravity, physics_dt=physics_dt,
                        joint_damping=joint_damping, torque_limit=torque_limit, coulomb_friction=coulomb_friction,
                        armature=armature, link_mass_error=link_mass_error,
                        actuator_time_constant=actuator_time_constant).to_xml_string()


def compose_root(model: str = "two_link", payload: float = 0.0, *, inertia: str = "exact", gravity: float = 9.81,
                 physics_dt: float = 1e-4, joint_damping: PerJoint = 0.0, torque_limit: tuple[float, ...] = (),
                 coulomb_friction: PerJoint = 0.0, armature: PerJoint = 0.0, link_mass_error: PerJoint = 0.0,
                 actuator_time_constant: PerJoint = 0.0) -> mjcf.RootElement:
    """The ``mjcf`` model of ``model`` carrying ``payload``.

    Everything after ``physics_dt`` is an imperfection of the true plant that the nominal model does
    not know: :func:`vsc_robot.scenario_nominal.nominal_model` composes without them. Each per-joint argument is
    one value for every joint or a tuple of one per joint (hinges in tree order); 0 leaves the model
    as the file has it.

    Args:
        model: Model name in ``assets/mjcf`` or a path.
        payload: Payload mass, kg.
        inertia: ``"exact"`` or ``"thesis"`` (two-link arm only, see :func:`thesis_link2_inertia`).
        gravity: Gravity magnitude, m/s^2, along -z.
        physics_dt: Simulator time step, s.
        joint_damping: Viscous damping per hinge, N m s/rad (joint ``damping``).
        torque_limit: Per-actuator clamp |ctrl_i| <= L_i, N m (MuJoCo ctrlrange, on the command); empty = none.
        coulomb_friction: Dry friction per hinge, N m (joint ``frictionloss``).
        armature: Reflected rotor inertia per hinge, kg m^2 (joint ``armature``: H(q) + diag(a)).
        link_mass_error: Fractional error d_i per link: link i's bodies (see :func:`link_bodies`) get
            mass (1 + d_i) m and inertia (1 + d_i) I, COMs unchanged.
        actuator_time_constant: First-order torque lag per actuator, s: T_i > 0 makes actuator i a
            ``<general dyntype="filterexact" dynprm="T_i" actearly="true">`` (see :func:`lag_actuators`).

    Returns:
        The dm_control ``mjcf`` root element.
    """
    root = mjcf.from_path(str(model_path(model)))
    body = root.find("body", "payload")
    if body is None or body.inertial is None:
        raise ScenarioError(f"plant.model: {model!r} has no body named 'payload' with an <inertial>")
    body.inertial.mass = float(payload)
    if inertia == "thesis":
        link2 = root.find("body", "link2")
        if link2 is None or link2.inertial is None:
            raise ScenarioError("plant.inertia: 'thesis' needs a two-link model with body 'link2'")
        i2 = thesis_link2_inertia(float(link2.inertial.mass), float(link2.inertial.pos[0]),
                                  float(body.pos[0]), float(payload))
        link2.inertial.diaginertia = [i2, i2, i2]
    root.option.gravity = [0.0, 0.0, -float(gravity)]
    root.option.timestep = float(physics_dt)
    joints = root.find_all("joint")
    errors = _per_joint(link_mass_error, len(joints), "plant.link_mass_error")
    if any(errors):
        for joint, err in zip(joints, errors):
            for b in link_bodies(joint.parent):
                if err and b.inertial is not None:
                    _scale_inertial(b.inertial, 1.0 + err)
    for attr, value, where in (("damping", joint_damping, "plant.joint_damping"),
                               ("frictionloss", coulomb_friction, "plant.coulomb_friction"),
                               ("armature", armature, "plant.armature")):
        values = _per_joint(value, len(joints), where)
        if any(values):
            for joint, v in zip(joints, values):
                setattr(joint, attr, v)
    if any(_per_joint(coulomb_friction, len(joints), "plant.coulomb_friction")):
        _solve_friction_per_arm(root.option)
    time_constants = _per_joint(actuator_time_constant, len(root.find_all("actuator")), "actuator.time_constant")
    if any(time_constants):
        lag_actuators(root, time_constants)
    if torque_limit:
        motors = root.find_all("actuator")
        if len(motors) != len(torque_limit):
            raise ScenarioError(f"plant.torque_limit: must be a list of {len(motors)} values (one per motor) "
                                f"(got {list(torque_limit)!r})")
        for motor, lim in zip(motors, torque_limit):
            motor.ctrllimited = "true"
            motor.ctrlrange = [-float(lim), float(lim)]
    return root


def _solve_friction_per_arm(option: mjcf.Element) -> None:
    """Solver options that keep a friction-loss solve the same alone and in a lockstep batch.

    Friction loss is a constraint, which MuJoCo solves per kinematic tree (its islands). Two of its
    choices are made for the whole model, so in a batch they would couple the runs' rounding (seen
    at 1e-16 on the Panda, growing with time): warm-starting picks one start for all islands (so
    every step starts from the unconstrained acceleration instead, a solver iteration or two more),
    and ``jacobian="auto"`` switches from dense to sparse arithmetic at 60 dofs (so it is dense,
    which MuJoCo picks anyway for one arm; the islands keep its cost per arm).
    """
    option.flag.warmstart = "disable"
    option.jacobian = "dense"


def _per_joint(value: PerJoint, n: int, where: str) -> tuple[float, ...]:
    if isinstance(value, (tuple, list)):
        if len(value) != n:
            raise ScenarioError(f"{where}: must be one value or a list of {n} values (one per joint) "
                                f"(got {list(value)!r})")
        return tuple(float(v) for v in value)
    return (float(value),) * n


def link_bodies(body: mjcf.Element) -> list[mjcf.Element]:
    """Link i of an arm: the body carrying joint i and every descendant it moves rigidly.

    The walk stops at bodies with a joint of their own (the next link) and skips the ``payload``
    body (its mass is ``payload``'s, known to the design as a range).

    Args:
        body: The body that holds joint i.

    Returns:
        The link's bodies, ``body`` first.
    """
    out = [body]
    for child in body.get_children("body"):
        if child.name != "payload" and not child.get_children("joint"):
            out.extend(link_bodies(child))
    return out


def _scale_inertial(inertial: mjcf.Element, factor: float) -> None:
    """Mass and inertia times ``factor`` about the same COM and principal axes (a density error)."""
    inertial.mass = float(inertial.mass) * factor
    for attr in ("diaginertia", "fullinertia"):
        value = getattr(inertial, attr)
        if value is not None:
            setattr(inertial, attr, [float(v) * factor for v in value])


_MOTOR_ATTRS = ("name", "joint", "gear", "ctrllimited", "ctrlrange", "forcelimited", "forcerange")


def lag_actuators(root: mjcf.RootElement, time_constants: tuple[float, ...]) -> None:
    """Replaces the joint motors by first-order-lag actuators, in place and in order.

    Actuator i becomes ``<general dyntype="filterexact" dynprm="T_i" actearly="true">`` (or
    ``dyntype="none"`` where T_i = 0, which is exactly a ``<motor>``). MuJoCo then applies
    tau_i = act_i with T_i d(act_i)/dt = clamp(ctrl_i) - act_i:

    * ``filterexact`` integrates the lag exactly over each physics step h under the held command,
      act(t + h) = ctrl + (act(t) - ctrl) e^{-h/T}, for any h/T (``filter``'s Euler step is off by
      O(h/T) and unstable for h > 2T);
    * ``actearly`` applies act(t + h) during the step (t, t + h], so T -> 0 gives the plain motor
      rather than a motor one physics step late;
    * the clamp is ctrlrange (``plant.torque_limit``), on the command like a drive's current limit;
      the lagged torque, a running average of clamped commands, stays within it.

    Args:
        root: Model whose actuators are all ``<motor joint=...>`` (the assets' convention).
        time_constants: T_i >= 0, s, one per actuator.

    Raises:
        ScenarioError: an actuator is not a joint motor.
    """
    motors = root.find_all("actuator")
    kept = []
    for motor in motors:
        if motor.tag != "motor" or motor.joint is None:
            raise ScenarioError(f"actuator.time_constant: actuator {motor.name!r} is a <{motor.tag}>, not a joint "
                                "<motor>")
        kept.append({a: getattr(motor, a) for a in _MOTOR_ATTRS if getattr(motor, a) is not None})
    for motor in motors:
        motor.remove()
    for attrs, tc in zip(kept, time_constants):
        if tc > 0:
            root.actuator.add("general", dyntype="filterexact", dynprm=[float(tc)], actearly="true", **attrs)
        else:
            root.actuator.add("general", **attrs)


def compose_batch(roots: list[mjcf.RootElement]) -> str:
    """One MJCF holding the arms of ``roots`` side by side: R independent kinematic trees.

    Run r's elements are prefixed ``r<r>/`` (dm_control's attachment scoping), so its joints and
    motors are the r-th block of n in qpos, qvel and ctrl. Nothing couples the trees (no contacts:
    every geom of the arms has contype = conaffinity = 0; friction solved per tree with the options
    of :func:`_solve_friction_per_arm`), so one ``mj_step`` of this model steps every run exactly as
    its own model would (tested bit for bit). Each arm keeps its own payload, masses, damping,
    friction, armature, actuator lags and limits.

    Args:
        roots: Models from :func:`compose_root`, all with the same timestep, gravity and integrator.

    Returns:
        The MJCF text.

    Raises:
        ValueError: the models differ in a model-wide option, or undamped arms with friction would
            share the model with damped arms (see :func:`vsc_robot.build.batch_key`).
    """
    if not roots:
        raise ValueError("compose_batch: no models")
    first = roots[0].option
    world = mjcf.RootElement(model="batch")
    for attr in ("timestep", "gravity", "integrator"):
        values = {repr(getattr(r.option, attr)) for r in roots}
        if len(values) > 1:
            raise ValueError(f"compose_batch: the models differ in option.{attr} ({sorted(values)})")
        setattr(world.option, attr, getattr(first, attr))
    frictional = [any(j.frictionloss for j in r.find_all("joint")) for r in roots]
    damped = [any(j.damping for j in r.find_all("joint")) for r in roots]
    if any(f and not d for f, d in zip(frictional, damped)) and any(damped):
        # With any damped joint, MuJoCo's Euler step recomputes every dof's acceleration through
        # (M + h D)^-1 (rounding a friction solve's result differently than the undamped arm alone).
        raise ValueError("compose_batch: undamped arms with friction cannot share a model with damped arms")
    if any(frictional):
        _solve_friction_per_arm(world.option)
    world.compiler.angle = roots[0].compiler.angle
    world.compiler.autolimits = roots[0].compiler.autolimits
    for i, root in enumerate(roots):
        root.model = f"r{i}"
        world.attach(root)
    return world.to_xml_string()
