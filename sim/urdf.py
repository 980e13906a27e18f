"""Reading the robot's URDF (and SRDF) for MuJoCo: the same file the controller's Pinocchio model uses.

MuJoCo's URDF importer has traps (docs/libraries.md §B.5): it does not resolve
``package://``, it names meshes by file basename and silently merges meshes that share one
(``torso/link.STL`` and ``gripper/link.STL``), and it drops visuals. So the geometry is
taken out of the URDF text before MuJoCo parses it (MuJoCo only reads the kinematic tree, joints,
limits and inertias), and :func:`link_geometry` returns every ``<collision>`` / ``<visual>`` element
with its absolute file path; :mod:`sim.model` adds them back with unique mesh names.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class LinkGeometry:
    """One ``<collision>`` or ``<visual>`` element of a URDF link."""

    link: str
    kind: str                     # "collision" | "visual"
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    shape: str                    # "mesh" | "box" | "cylinder" | "sphere"
    file: Path | None = None      # mesh: absolute path
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    size: tuple[float, ...] = ()  # box: full lengths; cylinder: (radius, length); sphere: (radius,)


def resolve_uri(uri: str, package_dir: Path, urdf_dir: Path) -> Path:
    """Absolute path of a ``package://`` / ``file://`` / relative mesh URI."""
    if uri.startswith("package://"):
        return Path(package_dir) / uri[len("package://"):]
    if uri.startswith("file://"):
        return Path(uri[len("file://"):])
    p = Path(uri)
    return p if p.is_absolute() else urdf_dir / p


def _floats(text: str | None, default: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(float(x) for x in text.split()) if text else default


def link_geometry(urdf_path: Path, package_dir: Path) -> list[LinkGeometry]:
    """Every collision and visual element of the URDF, in file order."""
    root = ET.parse(urdf_path).getroot()
    out: list[LinkGeometry] = []
    for link in root.iter("link"):
        for kind in ("collision", "visual"):
            for el in link.findall(kind):
                origin = el.find("origin")
                xyz = _floats(origin.get("xyz") if origin is not None else None, (0.0, 0.0, 0.0))
                rpy = _floats(origin.get("rpy") if origin is not None else None, (0.0, 0.0, 0.0))
                geom = el.find("geometry")
                if geom is None or len(geom) == 0:
                    continue
                g = geom[0]
                common = dict(link=link.get("name"), kind=kind, xyz=xyz, rpy=rpy)
                if g.tag == "mesh":
                    out.append(LinkGeometry(**common, shape="mesh",
                                            file=resolve_uri(g.get("filename"), package_dir, urdf_path.parent),
                                            scale=_floats(g.get("scale"), (1.0, 1.0, 1.0))))
                elif g.tag == "box":
                    out.append(LinkGeometry(**common, shape="box", size=_floats(g.get("size"), ())))
                elif g.tag == "cylinder":
                    out.append(LinkGeometry(**common, shape="cylinder",
                                            size=(float(g.get("radius")), float(g.get("length")))))
                elif g.tag == "sphere":
                    out.append(LinkGeometry(**common, shape="sphere", size=(float(g.get("radius")),)))
    return out


def kinematic_urdf_text(urdf_path: Path) -> str:
    """The URDF without any geometry, plus a ``<mujoco>`` compiler block, for ``MjSpec.from_string``.

    Joint ``<dynamics friction>`` (dry friction) is removed too: the paper's joint model is a pure
    spring (the stiff position servo) plus viscous damping, and dry friction makes the static
    equilibrium non-unique. Viscous ``damping`` is kept.
    """
    tree = ET.parse(urdf_path)
    root = tree.getroot()
    for link in root.iter("link"):
        for kind in ("collision", "visual"):
            for el in link.findall(kind):
                link.remove(el)
    for joint in root.iter("joint"):
        dyn = joint.find("dynamics")
        if dyn is not None and "friction" in dyn.attrib:
            del dyn.attrib["friction"]
    for old in root.findall("mujoco"):
        root.remove(old)
    mj = ET.Element("mujoco")
    ET.SubElement(mj, "compiler", discardvisual="true", strippath="false", balanceinertia="true",
                  fusestatic="true", autolimits="true")
    root.insert(0, mj)
    return ET.tostring(root, encoding="unicode")


def find_srdf(robot) -> Path | None:
    """The robot's SRDF: ``model.srdf`` in the robot config (relative to the distribution's share
    directory, like ``model.urdf``), else the single ``*.srdf`` in a ``srdf/`` folder next to the
    URDF's folder (example-robot-data's layout), else None."""
    if robot.srdf_path is not None:
        return Path(robot.srdf_path)
    candidates = sorted((Path(robot.urdf_path).parent.parent / "srdf").glob("*.srdf"))
    return candidates[0] if len(candidates) == 1 else None


def rotor_armature(srdf_path: Path | None, joint_names: list[str], default: float) -> np.ndarray:
    """Reflected rotor inertia ``rotorInertia · gear²`` (kg·m²) per joint from the SRDF's
    ``<rotor_params>`` (as example-robot-data's loader computes Pinocchio's ``armature``); joints
    without rotor parameters (or no SRDF) get ``default``."""
    out = np.full(len(joint_names), float(default))
    if srdf_path is None or not Path(srdf_path).exists():
        return out
    index = {j: i for i, j in enumerate(joint_names)}
    root = ET.parse(srdf_path).getroot()
    for params in root.iter("rotor_params"):
        for j in params.findall("joint"):
            name = j.get("name")
            if name in index:
                out[index[name]] = float(j.get("mass", 0.0)) * float(j.get("gear_ratio", 1.0)) ** 2
    return out
