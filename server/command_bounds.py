"""Bounds on command values from the robot's own numbers (issue 15, items 3 and 4).

A command that is finite but absurd (a push of 1e308 N, a goal 1e308 m away, a normal or a
quaternion of length 1e308) is refused here, with the field named, before it reaches the
Retargeter or the simulator. The same rules serve scenario files, bus commands and the HTTP API
(:func:`server.scenario_checks.check_action` calls :func:`check_bounds`).

The numbers (SI units, world frame):

- ``weight`` (N): the robot's total mass × g. A disturbance force and an override's normal force
  (one effector, and all of one command together) are at most the weight; a disturbance torque at
  most ``weight × base_height`` (N·m), the moment of the weight about the soles at the base.
- ``DISTURBANCE_MAX_DURATION`` (s): a push ends (the longest shipped one lasts 30 s).
- an override force lies in its contact's normal-force bounds (robot config, N, contact frame z)
  and its friction cone (tangential ≤ friction × normal).
- ``workspace`` (m, per effector): a goal lies within the sphere about the default base position
  whose radius is the effector's chain length from the base (the sum of the joint offsets along
  the chain: no posture reaches beyond it) plus the shortest support leg's chain (how far the
  base can lean over the feet). A ``delta`` is at most the sphere's diameter.
- normals and quaternions are unit vectors within ``UNIT_TOLERANCE``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GRAVITY = 9.81                   # m/s²
DISTURBANCE_MAX_DURATION = 60.0  # s
UNIT_TOLERANCE = 1e-3            # | |n| − 1 | for a normal or a quaternion


@dataclass(frozen=True)
class CommandBounds:
    weight: float                        # N
    base_height: float                   # m, default base height above the soles
    base_position: tuple[float, float, float]   # m, world, default posture
    workspace: dict[str, float]          # m, radius of each effector's goal sphere about base_position
    friction: dict[str, float]           # –, each effector's friction coefficient

    @classmethod
    def from_robot(cls, robot) -> CommandBounds:
        """From a loaded :class:`controller.robot.Robot`."""
        model = robot.model
        chain = {}
        for name, fid in robot.frame_ids.items():
            frame = model.frames[fid]
            length, j = float(np.linalg.norm(frame.placement.translation)), frame.parentJoint
            while j > 1:                                    # joint 1 is the floating base
                length += float(np.linalg.norm(model.jointPlacements[j].translation))
                j = model.parents[j]
            chain[name] = length
        supports = [n for n, e in robot.effectors.items() if e.support]
        lean = min(chain[n] for n in supports) if supports else 0.0
        base = robot.q_default[:3]
        return cls(weight=robot.total_mass * GRAVITY, base_height=float(base[2]),
                   base_position=tuple(float(x) for x in base),
                   workspace={n: chain[n] + lean for n in robot.effectors},
                   friction={n: float(e.friction) for n, e in robot.effectors.items()})


def _norm(v) -> float:
    """Euclidean norm without overflow (``math.hypot``: 1e308 components give 1.4e308, not inf)."""
    return math.hypot(*(float(x) for x in v))


def _unit(field: str, v, what: str) -> list[tuple[str, str, bool]]:
    n = _norm(v)
    if abs(n - 1.0) > UNIT_TOLERANCE:
        return [(field, f"{what} must be a unit vector (norm 1 ± {UNIT_TOLERANCE}), got norm {n:.6g}", False)]
    return []


def check_bounds(kind: str, a, b: CommandBounds, normal_force: dict[str, tuple[float, float]]
                 ) -> list[tuple[str, str, bool]]:
    """The value bounds of one action (``kind`` a scenario action key, ``a`` its model or the
    forces mapping of ``override_force``); ``normal_force`` maps effectors to their config bounds
    (N). Returns ``(field, message, False)`` triples (no state allows these)."""
    errors: list[tuple[str, str, bool]] = []
    if kind == "move" and a.effector in b.workspace:
        radius = b.workspace[a.effector]
        if a.position is not None:
            d = _norm(np.subtract(a.position, b.base_position))
            if not d <= radius:
                errors.append(("move.position", f"{d:.6g} m from the base's default position, outside "
                                                f"{a.effector}'s workspace (radius {radius:.3f} m)", False))
        if a.delta is not None and not _norm(a.delta) <= 2.0 * radius:
            errors.append(("move.delta", f"{_norm(a.delta):.6g} m is longer than {a.effector}'s workspace "
                                         f"(diameter {2.0 * radius:.3f} m)", False))
        if a.orientation is not None:
            errors += _unit("move.orientation", a.orientation, "a quaternion [x, y, z, w]")
    elif kind == "contact" and a.normal is not None:
        errors += _unit("contact.normal", a.normal, "a contact normal")
    elif kind == "override_force":
        total = 0.0
        for name, f in a.items():
            if name not in normal_force:
                continue
            lo, hi = normal_force[name]
            hi = min(hi, b.weight)
            fz, ft = float(f[2]), math.hypot(float(f[0]), float(f[1]))
            if not lo <= fz <= hi:
                errors.append((f"override_force.{name}", f"normal force {fz:.6g} N is outside [{lo:g}, {hi:.1f}] N "
                                                         f"({name}'s bounds and the robot's weight)", False))
            elif not ft <= b.friction[name] * fz:
                errors.append((f"override_force.{name}", f"tangential force {ft:.6g} N is outside {name}'s friction "
                                                         f"cone ({b.friction[name]:g} × {fz:.1f} N)", False))
            else:
                total += fz
        if total > b.weight:
            errors.append(("override_force", f"normal forces sum to {total:.1f} N, above the robot's weight "
                                             f"{b.weight:.1f} N", False))
    elif kind == "disturbance":
        moment = b.weight * b.base_height
        if not _norm(a.force) <= b.weight:
            errors.append(("disturbance.force", f"{_norm(a.force):.6g} N is above the robot's weight "
                                                f"{b.weight:.1f} N", False))
        if not _norm(a.torque) <= moment:
            errors.append(("disturbance.torque", f"{_norm(a.torque):.6g} N·m is above weight × base height "
                                                 f"{moment:.1f} N·m", False))
        if not a.duration <= DISTURBANCE_MAX_DURATION:
            errors.append(("disturbance.duration", f"{a.duration:.6g} s is above {DISTURBANCE_MAX_DURATION:g} s",
                           False))
    return errors
