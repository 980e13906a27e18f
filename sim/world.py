"""Environment objects in the MuJoCo world: the floor (always there), walls and boxes.

All are static geoms of the world body, in the project's world frame (z up, floor at z = 0).
They collide with the robot's contact geoms (soles, hand spheres: ``CONTACT_BIT``); the floor also
collides with the robot's link geoms (``BODY_BIT``), which is how a fall is detected. Environment
geoms have ``priority`` 1, so their friction and contact softness decide each contact.
"""

from __future__ import annotations

from collections.abc import Iterable

import mujoco
import numpy as np
import pinocchio as pin
from pydantic import TypeAdapter

from seiko_teleop.sim.options import SimOptions
from seiko_teleop.sim.spec import Box, Wall, WorldObject

CONTACT_BIT = 1   # robot geoms that touch the environment (soles, hand spheres)
BODY_BIT = 2      # robot link geoms (collide with the floor only: fall detection)
FLOOR_NAME = "floor"

_world_adapter = TypeAdapter(WorldObject)


def parse_world(world: Iterable) -> list[Wall | Box]:
    """Validate a world list: each entry a Wall/Box or a dict (pydantic errors name the key)."""
    out = []
    for obj in world or ():
        out.append(obj if isinstance(obj, Wall | Box) else _world_adapter.validate_python(obj))
    return out


def mat_to_mjquat(R: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion ``[w x y z]`` of a rotation matrix (border conversion)."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, float).reshape(9))
    return q


def wall_frame(wall: Wall) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (columns: width axis, height axis, normal) and centre of a wall's box.

    The box's front face is the plane through ``position`` with normal ``normal`` (pointing at the
    robot); the box lies behind it, ``thickness`` deep, ``size`` = (width, height) centred on
    ``position``. The width axis is horizontal (world x when the normal is vertical).
    """
    n = np.asarray(wall.normal, float)
    n = n / np.linalg.norm(n)
    up = np.array([0.0, 0.0, 1.0])
    x = np.cross(up, n)
    if np.linalg.norm(x) < 1e-6:           # horizontal wall (ceiling/floor-like): width along world x
        x = np.array([1.0, 0.0, 0.0]) - n[0] * n
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    R = np.column_stack([x, y, n])
    centre = np.asarray(wall.position, float) - 0.5 * wall.thickness * n
    return R, centre


def object_box(obj: Wall | Box) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The box of a world object: full edge lengths (m), rotation (box axes in the world) and
    centre (m, world). A wall's box lies behind its face (:func:`wall_frame`). The MuJoCo world
    and the ``P/robot/world`` shapes both take their geometry from here."""
    if isinstance(obj, Wall):
        R, centre = wall_frame(obj)
        return np.array([obj.size[0], obj.size[1], obj.thickness], float), R, centre
    return np.asarray(obj.size, float), pin.rpy.rpyToMatrix(*obj.rpy), np.asarray(obj.position, float)


def _env_geom(spec: mujoco.MjSpec, name: str, opts: SimOptions, friction: float, conaffinity: int):
    g = spec.worldbody.add_geom()
    g.name = name
    g.contype = 0
    g.conaffinity = conaffinity
    g.condim = opts.contact_condim
    g.priority = 1
    g.friction = [friction, 0.005, 0.0001]
    g.solref = list(opts.solref)
    g.solimp = list(opts.contact_solimp)
    g.group = 0
    return g


def add_environment(spec: mujoco.MjSpec, world: Iterable, opts: SimOptions) -> list[str]:
    """Add the floor and every world object to ``spec``; returns the geom names in order."""
    floor = _env_geom(spec, FLOOR_NAME, opts, opts.floor_friction, CONTACT_BIT | BODY_BIT)
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [0.0, 0.0, 1.0]           # infinite plane
    floor.rgba = [0.8, 0.8, 0.8, 1.0]
    names = [FLOOR_NAME]
    for i, obj in enumerate(parse_world(world)):
        name = f"world_{i}_{obj.type}"
        g = _env_geom(spec, name, opts, obj.friction, CONTACT_BIT)
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.rgba = [0.6, 0.5, 0.4, 1.0]
        size, R, centre = object_box(obj)
        g.size = 0.5 * size
        g.pos = centre
        g.quat = mat_to_mjquat(R)
        names.append(name)
    return names
