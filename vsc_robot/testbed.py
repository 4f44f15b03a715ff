"""Your own controller in the testbed's loop: the public entry points.

A controller is anything with ``__call__(t, q_meas) -> tau`` (and optionally ``reset(t0, q_meas0)``
and named signals, see :mod:`vsc_robot.controller`); a plain function works too.
:func:`run_controller` runs it on a scenario's plant, sensor, actuator and desired path, exactly as
the built-in compositions run, applies the torque it *returns*, and gives back the same
:class:`~vsc_robot.trajectory.Trajectory` every run produces (metrics:
:func:`vsc_robot.metrics.compute`). :func:`write_controller_run` writes the run directory a
built-in run has (metrics, trajectory, recording; ``vsc-robot report`` reads it), and
:func:`load_controller` makes a controller from ``FILE.py:NAME``, as ``vsc-robot run --controller``
does.

Examples:
    >>> import numpy as np, vsc_robot
    >>> s = vsc_robot.load_scenario("oh1994_two_link", {"sim.duration": 0.2})
    >>> nominal = vsc_robot.nominal_model(s)
    >>> def hold(t, q_meas):                      # gravity compensation at the measured pose
    ...     return nominal.gravity(q_meas)
    >>> traj = vsc_robot.run_controller(s, hold)
    >>> traj.tau.shape
    (2001, 2)
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.util
import json
import re
import sys
import time
from pathlib import Path
from typing import Any

from vsc_robot import build as build_mod
from vsc_robot import scenario as scenario_mod
from vsc_robot.nominal import NominalModel
from vsc_robot.errors import ControllerError, ScenarioError, SimulationDiverged
from vsc_robot.scenario import Scenario
from vsc_robot.simulate import raised, simulate
from vsc_robot.trajectory import Trajectory


def load_scenario(path_or_name: str | Path = scenario_mod.DEFAULT_SCENARIO,
                  overrides: dict[str, Any] | None = None) -> Scenario:
    """A validated scenario from a TOML file or a name in ``scenarios/``, with dotted overrides."""
    return scenario_mod.load(path_or_name, overrides)


def _scenario(s: Scenario | str | Path, overrides: dict[str, Any] | None) -> Scenario:
    if isinstance(s, Scenario):
        return scenario_mod.from_dict(scenario_mod.apply_overrides(s.to_dict(), overrides)) if overrides else s
    return load_scenario(s, overrides)


def desired_path(s: Scenario | str | Path):
    """The scenario's desired path: ``path(t) -> (theta_d, theta_d', theta_d'')``, shapes (n,) (rad, rad/s, rad/s^2)."""
    from vsc_robot import paths

    return paths.from_spec(_scenario(s, None).path)


def nominal_model(s: Scenario | str | Path) -> NominalModel:
    """The scenario's nominal model (Pinocchio, nominal payload): ``mass_matrix(q)``, ``bias(q, qd)``, ``gravity(q)``."""
    return build_mod.nominal_model(_scenario(s, None))


def run_controller(s: Scenario | str | Path, controller, *, overrides: dict[str, Any] | None = None,
                   label: str | None = None) -> Trajectory:
    """Runs ``controller`` in the scenario's closed loop and returns the trajectory.

    The plant, sensor (delay, bias, noise from the scenario's seed, quantization), actuator (limits,
    slew limit, lag), desired path, horizon and divergence guard are the scenario's; its
    ``[estimator]`` and ``[controller]`` law fields are not used. The plant gets the torque the
    controller returns, through the actuator.

    Args:
        s: A scenario, or a scenario file / name in ``scenarios/``.
        controller: ``controller(t, q_meas) -> tau`` (shape (n,) in rad, (n,) out in N m), optionally with
            ``reset(t0, q_meas0)``, ``signal_names``, ``signals`` (shape (len(signal_names), n), updated per
            call) and ``signal_info`` (name -> (description, unit)).
        overrides: Dotted scenario overrides, e.g. ``{"sim.duration": 1.0}``.
        label: Name of the controller in the trajectory's ``info`` (default: its class or function name).

    Returns:
        The trajectory: the common fields (``q``, ``qd``, ``q_meas``, ``theta_d``..., ``tau_cmd``, ``tau``)
        and the controller's named signals.

    Raises:
        vsc_robot.errors.ControllerError: the controller returned a torque of the wrong shape or a
            non-finite one (the message names the time and the joint).
        vsc_robot.errors.SimulationDiverged: the state left the scenario's sane range.
    """
    sc = _scenario(s, overrides)
    rig = build_mod.build_rig(sc)
    info = {"controller": label} if label else None
    return simulate(rig.plant, controller, q0=rig.q0, qd0=rig.qd0, duration=sc.sim.duration,
                    control_dt=sc.control_dt, sensor=rig.sensor, ref=rig.ref,
                    slew_limit=sc.actuator.slew_limit or None, max_abs_velocity=sc.sim.max_abs_velocity, info=info)


def designer_view(s: Scenario) -> Scenario:
    """The scenario as the controller's designer knows it: the plant's true payload and imperfections hidden.

    The true payload becomes the nominal one, and the plant's viscous and Coulomb friction, rotor
    inertia and link mass errors become zero: the nominal model's view, which the built-in parts get
    too. Kept: the arm, the path, the control period, the torque limits, the sensor's figures
    (noise, quantization, delay: a datasheet's) and the actuator's, which a designer would know.
    """
    p = dataclasses.replace(s.plant, payload=s.nominal.payload, joint_damping=0.0, coulomb_friction=0.0,
                            armature=0.0, link_mass_error=0.0)
    return dataclasses.replace(s, plant=p)


#: ``FILE.py:NAME`` or ``package.module:NAME``; NAME a Python identifier.
SPEC_RULE = re.compile(r"^(?P<source>[^:]+):(?P<attr>[A-Za-z_][A-Za-z0-9_]*)$")


def load_controller(spec: str, s: Scenario | str | Path):
    """The controller ``spec`` names, made for scenario ``s``.

    ``spec`` is ``FILE.py:NAME`` (a Python file, relative to the current directory or absolute) or
    ``MODULE:NAME`` (an importable module). ``NAME`` is called with :func:`designer_view` of the
    scenario and returns the controller: a factory ``make(scenario)``, or a class whose constructor
    takes the scenario. That view gives the controller what its designer may know: the desired path
    (:func:`desired_path`), the nominal model (:func:`nominal_model`), the control period
    ``scenario.control_dt``, the torque limits, the sensor's figures; never the plant's state, its
    true payload or its unmodelled friction, rotor inertia and mass errors.

    Args:
        spec: Where the controller's factory is, ``FILE.py:NAME`` or ``MODULE:NAME``.
        s: The scenario the controller is made for (or its file / name).

    Returns:
        The controller (callable as ``controller(t, q_meas) -> tau``).

    Raises:
        ScenarioError: ``spec`` is malformed, the file or module or NAME does not exist, or NAME
            did not give a callable.
        ControllerError: importing the file or calling NAME raised (the message names the exception
            and the line).
    """
    sc = _scenario(s, None)
    m = SPEC_RULE.match(spec.strip())
    if not m:
        raise ScenarioError(f"--controller {spec}: expected FILE.py:NAME or MODULE:NAME, NAME a factory taking the "
                            "scenario (e.g. my_controller.py:make)")
    source, attr = m["source"], m["attr"]
    module = _import_source(spec, source)
    factory = getattr(module, attr, None)
    if factory is None:
        raise ScenarioError(f"--controller {spec}: {source} defines no {attr!r}")
    if not callable(factory):
        raise ScenarioError(f"--controller {spec}: {attr} is a {type(factory).__name__}, not a factory taking the "
                            "scenario")
    try:
        controller = factory(designer_view(sc))
    except SystemExit as exc:  # sys.exit() in the user's code is a failure of it, not the end of vsc-robot
        raise ControllerError(f"--controller {spec}: {attr}(scenario) called sys.exit({exc.code!r})") from None
    except Exception as exc:  # noqa: BLE001 - the user's code: one named error, the original chained
        raise ControllerError(f"--controller {spec}: {attr}(scenario) raised {raised(exc)}") from exc
    if not callable(controller):
        raise ScenarioError(f"--controller {spec}: {attr}(scenario) returned a {type(controller).__name__}, not a "
                            "controller (callable as controller(t, q_meas) -> tau)")
    return controller


def _import_source(spec: str, source: str):
    if source.endswith(".py"):
        path = Path(source).expanduser()
        if not path.is_file():
            raise ScenarioError(f"--controller {spec}: {path} is not a file")
        name = "vsc_robot_user_" + re.sub(r"\W", "_", path.stem) + "_" + hashlib.sha256(
            str(path.resolve()).encode()).hexdigest()[:8]
        loader_spec = importlib.util.spec_from_file_location(name, path)
        if loader_spec is None or loader_spec.loader is None:
            raise ScenarioError(f"--controller {spec}: {path} cannot be imported as Python")
        module = importlib.util.module_from_spec(loader_spec)
        sys.modules[name] = module  # dataclasses and pickling look classes up by module name
        try:
            loader_spec.loader.exec_module(module)
        except SystemExit as exc:
            sys.modules.pop(name, None)
            raise ControllerError(f"--controller {spec}: importing {path} called sys.exit({exc.code!r})") from None
        except Exception as exc:  # noqa: BLE001 - the user's code (SyntaxError included)
            sys.modules.pop(name, None)
            raise ControllerError(f"--controller {spec}: importing {path} raised {raised(exc)}") from exc
        return module
    try:
        return importlib.import_module(source)
    except ModuleNotFoundError as exc:
        if exc.name and source.startswith(exc.name):
            raise ScenarioError(f"--controller {spec}: no module named {exc.name!r} (give FILE.py:NAME for a "
                                "file)") from None
        raise ControllerError(f"--controller {spec}: importing {source} raised {raised(exc)}") from exc
    except Exception as exc:  # noqa: BLE001
        raise ControllerError(f"--controller {spec}: importing {source} raised {raised(exc)}") from exc


def spec_label(spec: str) -> str:
    """The readable part of a user's controller in a run or sweep name: ``FILE.NAME`` (``a.make`` for
    ``a.py:make``) or ``MODULE.NAME``; the name's digest covers the absolute path (:func:`absolute_spec`)."""
    source, _, attr = spec.strip().rpartition(":")
    stem = Path(source).stem if source.endswith(".py") else source
    return re.sub(r"[^A-Za-z0-9_.\-]", "_", f"{stem}.{attr}")


def absolute_spec(spec: str) -> str:
    """``FILE.py:NAME`` with FILE made absolute (pool and Dask workers, and a later resume, may start
    elsewhere); ``MODULE:NAME`` as given."""
    source, _, attr = spec.strip().rpartition(":")
    return f"{Path(source).expanduser().resolve()}:{attr}" if source.endswith(".py") else spec.strip()


def source_sha256(spec: str) -> str | None:
    """SHA-256 of the file a ``FILE.py:NAME`` spec names (None for ``MODULE:NAME`` or a missing file)."""
    source = spec.rsplit(":", 1)[0]
    path = Path(source)
    if not source.endswith(".py") or not path.is_file():
        return None
    return hashlib.sha256(path.read_bytes()).hexdigest()


def controller_provenance(spec: str, controller) -> dict:
    """What ``controller.json`` records of a user's controller: its spec, label and the source file's SHA-256."""
    from vsc_robot.simulate import _name_of

    source = spec.rsplit(":", 1)[0]
    return {"spec": spec, "label": getattr(controller, "label", None) or f"user controller {_name_of(controller)}",
            "source": str(Path(source).resolve()) if source.endswith(".py") else source,
            "source_sha256": source_sha256(spec)}


# The child-process machinery lives in vsc_robot.isolation (no import circle with run); its names stay here.
from vsc_robot.isolation import STOP_GRACE_S, _interrupts_held, _stop_child, run_isolated  # noqa: E402,F401


def write_controller_run(s: Scenario | str | Path, controller, out_root: str | Path, *, name: str | None = None,
                         overrides: dict[str, Any] | None = None, record: bool = True, keep_trajectory: bool = True,
                         provenance: dict | None = None, label: str | None = None, isolate: bool = False,
                         wall_timeout: float | None = None):
    """Runs ``controller`` as :func:`run_controller` does and writes the run directory a built-in run has.

    ``out_root/<name>/`` gets ``scenario.json``, ``metrics.json``, ``trajectory.npz``, ``recording.rrd``
    and ``controller.json`` (``provenance``, or the controller's label), atomically
    (:func:`vsc_robot.outputs.atomic_dir`); ``vsc-robot report`` draws its figures. A diverged run
    writes ``failed.json`` instead of the results, like a built-in one.

    Args:
        s: A scenario, or a scenario file / name in ``scenarios/``.
        controller: The controller (see :func:`run_controller`).
        out_root: Parent directory of the run directory.
        name: Run directory name (default: ``<scenario>__controller=<its name>``).
        overrides: Dotted scenario overrides.
        record: Write ``recording.rrd``.
        keep_trajectory: Write ``trajectory.npz``.
        provenance: What ``controller.json`` holds (default: the label only; :func:`controller_provenance`
            for a controller loaded from a spec).
        label: Name of the controller in the trajectory's ``info``.
        isolate: Simulate and write in a child process (:func:`run_isolated`), so that a stuck controller (a
            numba loop, or Python code that swallows KeyboardInterrupt) can be stopped; the command line
            and sweeps do.
        wall_timeout: With ``isolate``: the run's wall-clock budget, s (None: none).

    Returns:
        The :class:`vsc_robot.run.RunResult`.

    Raises:
        ControllerError: the controller broke the protocol or raised (nothing is written).
    """
    from vsc_robot import preflight
    from vsc_robot.run import check_not_reserved, run_name, write_run
    from vsc_robot.simulate import _name_of

    sc = _scenario(s, overrides)
    name = name or run_name(sc, {"controller": label or _name_of(controller)})
    check_not_reserved(name)
    preflight.check_memory(sc.sim.duration, sc.control_dt, len(sc.initial.e0) // 2 or 1)
    rig = build_mod.build_rig(sc)
    preflight.check_run(out_root, name, sc.sim.duration, sc.control_dt, rig.plant.n_joints)
    info = {"controller": label} if label else None

    def closed_loop():
        try:
            return simulate(rig.plant, controller, q0=rig.q0, qd0=rig.qd0, duration=sc.sim.duration,
                            control_dt=sc.control_dt, sensor=rig.sensor, ref=rig.ref,
                            slew_limit=sc.actuator.slew_limit or None, max_abs_velocity=sc.sim.max_abs_velocity,
                            info=info)
        except SimulationDiverged as exc:
            return exc

    t0 = time.perf_counter()
    # Only the closed loop runs in the child; this process writes the files (and the recording: Rerun's
    # native threads do not survive a fork).
    outcome = run_isolated(closed_loop, wall_timeout=wall_timeout, what=f"run {name}") if isolate else closed_loop()
    wall = time.perf_counter() - t0
    record_of = provenance or {"label": label or getattr(controller, "label", None)
                               or f"user controller {_name_of(controller)}"}
    return write_run(rig, outcome, out_root, name, record, wall, keep_trajectory,
                     extra_files={"controller.json": json.dumps(record_of, indent=2)})
