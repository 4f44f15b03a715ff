"""n-DOF arms from example-robot-data: installed URDF -> full-precision MJCF (no simulator import).

The URDFs ship as data inside the ``example-robot-data`` wheel (under
``cmeel.prefix/share/example-robot-data/robots``); they are located through
``importlib.metadata``, never downloaded. The MJCF is written here as text, not
through MuJoCo's URDF importer, because (checked against mujoco 4):

* MuJoCo does not resolve ``package://`` mesh URIs, so a URDF with visuals
  does not load; stripping ``<visual>``/``<collision>`` keeps the ``<inertial>``s,
  which is all the dynamics needs.
* ``mj_saveLastXML`` writes 6 significant digits; this module writes ``repr``
  floats (17 digits), so the plant and the nominal model see the same numbers.
* MuJoCo's importer turns URDF ``<dynamics>`` into joint damping/friction, and
  ``<limit>`` into joint-limit constraints and (effort) actuator clamps.

What the generated plant keeps, decided explicitly so that MuJoCo and Pinocchio
describe the same rigid-body dynamics: link inertials, joint frames and axes.
What it drops: damping, friction, armature (URDF has none), joint-limit
constraints (the ranges are kept as information with ``limited="false"``) and
effort clamps (``<motor>`` without ``ctrlrange``). Prismatic finger joints are
frozen at zero (the fingers become fixed bodies that keep their mass).

Convention (see :mod:`vsc_robot.models`): one hinge per DOF, one ``<motor>`` per
hinge, and a jointless body named ``payload`` with an ``<inertial>`` at the tool
frame.
"""

from __future__ import annotations

import importlib.metadata
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from vsc_robot.errors import ScenarioError


@dataclass(frozen=True)
class ArmSource:
    """Where an arm comes from in example-robot-data.

    Attributes:
        name: Model name (the MJCF file is ``assets/mjcf/<name>.xml``).
        urdf: Path of the URDF relative to the ``robots`` folder.
        tool_link: URDF link whose frame carries the payload.
        description: One line for the MJCF header.
    """

    name: str
    urdf: str
    tool_link: str
    description: str


ARMS: dict[str, ArmSource] = {
    "ur5": ArmSource("ur5", "ur_description/urdf/ur5_robot.urdf", "tool0",
                     "Universal Robots UR5, 6 revolute joints; payload at tool0"),
    "panda": ArmSource("panda", "panda_description/urdf/panda.urdf", "panda_hand_tcp",
                       "Franka Emika Panda, 7 arm joints (fingers frozen at 0); payload at panda_hand_tcp"),
}


def robots_dir() -> Path:
    """The installed example-robot-data ``robots`` folder (found via importlib.metadata).

    Raises:
        ScenarioError: the package or its data is not installed.
    """
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        raise ScenarioError("plant.model: example-robot-data is not installed (pip install example-robot-data)") \
            from None
    for f in dist.files or ():
        parts = Path(str(f)).parts
        if "robots" in parts and parts[-1].endswith(".urdf"):
            root = Path(str(f.locate())).parents[len(parts) - parts.index("robots") - 2]
            if root.name == "robots":
                return root
    raise ScenarioError("plant.model: example-robot-data has no robots/ folder with URDFs")


def urdf_path(arm: str) -> Path:
    """Absolute path of an arm's URDF in the installed data."""
    if arm not in ARMS:
        raise ScenarioError(f"arm: unknown arm {arm!r} (available: {', '.join(sorted(ARMS))})")
    p = robots_dir() / ARMS[arm].urdf
    if not p.exists():
        raise ScenarioError(f"arm: {p} is missing from example-robot-data")
    return p


def strip_geometry(urdf_text: str) -> str:
    """The URDF without ``<visual>`` and ``<collision>`` (whose meshes MuJoCo cannot resolve)."""
    root = ET.fromstring(urdf_text)
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                link.remove(el)
    return ET.tostring(root, encoding="unicode")


# ------------------------------------------------------------------------------------ conversion


def _floats(text: str | None, default: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split()) if text else default


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def _quat_rpy(rpy: tuple[float, float, float]) -> tuple[float, float, float, float]:
    """URDF fixed-axis roll-pitch-yaw -> MuJoCo quaternion (w, x, y, z): R = Rz(y) Ry(p) Rx(r)."""
    r, p, y = (0.5 * a for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def _origin_attrs(el: ET.Element | None) -> dict[str, str]:
    if el is None:
        return {}
    xyz = _floats(el.get("xyz"), (0.0, 0.0, 0.0))
    rpy = _floats(el.get("rpy"), (0.0, 0.0, 0.0))
    out = {}
    if any(xyz):
        out["pos"] = _fmt(xyz)
    if any(rpy):
        out["quat"] = _fmt(_quat_rpy(rpy))
    return out


def _inertial(link: ET.Element) -> ET.Element | None:
    inert = link.find("inertial")
    if inert is None:
        return None
    mass = float(inert.find("mass").get("value"))
    if mass <= 0:
        return None
    i = inert.find("inertia")
    full = [float(i.get(k, 0.0)) for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")]
    attrs = {"mass": repr(mass), "fullinertia": _fmt(full)}
    o = _origin_attrs(inert.find("origin"))
    attrs["pos"] = o.get("pos", "0 0 0")
    if "quat" in o:
        attrs["quat"] = o["quat"]
    return ET.Element("inertial", attrs)


def urdf_to_mjcf(urdf_text: str, source: ArmSource, physics_dt: float = 1e-4, gravity: float = 9.81) -> str:
    """Converts an arm's URDF to MJCF text following the project's conventions.

    Args:
        urdf_text: URDF XML.
        source: The arm's description (tool link, name).
        physics_dt: MuJoCo time step, s (``models.compose`` overrides it per run).
        gravity: Gravity magnitude, m/s^2, along -z.

    Returns:
        MJCF XML with 17-significant-digit numbers.
    """
    root = ET.fromstring(strip_geometry(urdf_text))
    links = {l.get("name"): l for l in root.findall("link")}
    children: dict[str, list[ET.Element]] = {}
    child_links = set()
    for j in root.findall("joint"):  # top level only: <transmission> also holds <joint>s
        parent = j.find("parent").get("link")
        children.setdefault(parent, []).append(j)
        child_links.add(j.find("child").get("link"))
    roots = [n for n in links if n not in child_links]
    if len(roots) != 1:
        raise ScenarioError(f"arm {source.name}: expected one root link, got {roots}")
    if source.tool_link not in links:
        raise ScenarioError(f"arm {source.name}: no link {source.tool_link!r}")

    mj = ET.Element("mujoco", {"model": source.name})
    ET.SubElement(mj, "compiler", {"angle": "radian", "autolimits": "true"})
    ET.SubElement(mj, "option", {"timestep": repr(physics_dt), "gravity": f"0 0 {-gravity!r}",
                                 "integrator": "Euler"})
    world = ET.SubElement(mj, "worldbody")
    ET.SubElement(world, "light", {"pos": "0 -2 2", "dir": "0 1 -1"})
    actuator = ET.Element("actuator")
    hinges: list[str] = []

    def add_link(name: str, parent_el: ET.Element, joint: ET.Element | None) -> None:
        attrs = {"name": name}
        if joint is not None:
            attrs.update(_origin_attrs(joint.find("origin")))
        if joint is None and name == "world":  # a URDF "world" link is MuJoCo's worldbody itself
            for j in children.get(name, []):
                add_link(j.find("child").get("link"), parent_el, j)
            return
        body = ET.SubElement(parent_el, "body", attrs)
        inertial = _inertial(links[name])
        if inertial is not None:
            body.append(inertial)
        if joint is not None and joint.get("type") in ("revolute", "continuous"):
            axis = _floats(joint.find("axis").get("xyz") if joint.find("axis") is not None else None,
                           (1.0, 0.0, 0.0))
            jattrs = {"name": joint.get("name"), "type": "hinge", "axis": _fmt(axis)}
            lim = joint.find("limit")
            if joint.get("type") == "revolute" and lim is not None:
                # Kept as information (path design, sampling); not enforced: limited="false".
                jattrs["range"] = _fmt((float(lim.get("lower")), float(lim.get("upper"))))
                jattrs["limited"] = "false"
            ET.SubElement(body, "joint", jattrs)
            hinges.append(joint.get("name"))
        elif joint is not None and joint.get("type") not in ("fixed", "prismatic"):
            raise ScenarioError(f"arm {source.name}: joint {joint.get('name')} of type {joint.get('type')!r} "
                                f"is not supported")
        if name == source.tool_link:
            ET.SubElement(body, "site", {"name": "tool", "pos": "0 0 0", "size": "0.01"})
            pay = ET.SubElement(body, "body", {"name": "payload", "pos": "0 0 0"})
            ET.SubElement(pay, "inertial", {"pos": "0 0 0", "mass": "0", "diaginertia": "0 0 0"})
        for j in children.get(name, []):
            add_link(j.find("child").get("link"), body, j)

    add_link(roots[0], world, None)
    for h in hinges:
        ET.SubElement(actuator, "motor", {"name": f"tau_{h}", "joint": h})
    mj.append(actuator)
    ET.indent(mj, "  ")
    header = (f"<!-- {source.description}.\n"
              f"     Generated by scripts/make_arm_mjcf.py from example-robot-data {_erd_version()}:\n"
              f"     {source.urdf}. Do not edit by hand.\n"
              f"     Kept: link inertials (17 digits), joint frames and axes; joint ranges as information only\n"
              f"     (limited=\"false\").\n"
              f"     Dropped, so that MuJoCo matches Pinocchio's rigid-body model: URDF <dynamics> damping and\n"
              f"     friction, armature (none in the URDF), joint-limit constraints, effort clamps (no ctrlrange),\n"
              f"     visual/collision geometry; prismatic finger joints frozen at 0. -->\n")
    return header + ET.tostring(mj, encoding="unicode") + "\n"


def _erd_version() -> str:
    try:
        return importlib.metadata.version("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        return "?"


def arm_mjcf(arm: str, physics_dt: float = 1e-4, gravity: float = 9.81) -> str:
    """MJCF text of an example-robot-data arm (``"ur5"`` or ``"panda"``)."""
    return urdf_to_mjcf(urdf_path(arm).read_text(), ARMS[arm], physics_dt=physics_dt, gravity=gravity)


def hinge_limits(mjcf_text: str) -> list[tuple[float, float]]:
    """Joint ranges recorded in an MJCF (``range``), one per hinge in tree order; (-inf, inf) if none, rad."""
    root = ET.fromstring(mjcf_text)
    out = []
    for j in root.iter("joint"):
        if j.get("type", "hinge") == "hinge":
            r = _floats(j.get("range"), (-math.inf, math.inf))
            out.append((r[0], r[1]))
    return out
