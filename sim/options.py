"""Simulation settings: physics, the joint servos, contacts, fall detection.

Defaults are generic; a robot config overrides any field in its ``[sim]`` table (same names: the
fall height and the body aliases are robot-specific: every shipped config sets them), and a caller may
override them again with keyword arguments (:meth:`SimOptions.from_robot`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field


@dataclass(frozen=True)
class SimOptions:
    timestep: float = 0.001            # s, physics step (≤ 1 ms)
    #: Servo damping ``kv = kp · servo_damping_time`` (N·m·s/rad), i.e. the servo's spring-damper time
    #: constant in s. When None, ``servo_dampratio`` is used instead (MuJoCo ``dampratio``).
    servo_damping_time: float | None = 0.05
    servo_dampratio: float = 1.0
    #: kg·m², rotor armature of joints the SRDF gives no ``rotor_params`` for (e.g. grippers).
    default_armature: float = 0.01
    floor_friction: float = 1.0
    #: Contact softness (MuJoCo solref ``[timeconst, dampratio]`` and solimp), used by every contact
    #: with the environment. timeconst is raised to 2 × timestep if smaller (MuJoCo's stability rule).
    contact_timeconst: float = 0.005
    contact_dampratio: float = 1.0
    contact_solimp: tuple[float, float, float, float, float] = (0.95, 0.99, 0.001, 0.5, 2.0)
    contact_condim: int = 3
    impratio: float = 10.0             # elliptic friction cones; > 1 makes friction hard (no creep)
    sole_thickness: float = 0.01       # m, the sole box lies in [0, thickness] above the sole plane
    #: Robot link collision meshes (other than feet and hands) collide with the floor only; a
    #: contact there means the robot fell. Off: only the base height detects a fall (faster build).
    body_collisions: bool = True
    visual_meshes: bool = False        # add the URDF visuals (group 2, no collision) for rendering
    fall_height: float = 0.6           # m, the base below this height means a fall
    #: Aliases accepted by disturbances, alias -> URDF link (``torso``, ``pelvis``, ``base``: the config's).
    body_aliases: dict[str, str] = field(default_factory=dict)

    @classmethod
    def from_robot(cls, robot, **overrides) -> SimOptions:
        """Defaults, then the robot config's ``[sim]`` table, then ``overrides``."""
        names = {f.name for f in dataclasses.fields(cls)}
        cfg = dict(robot.config.sim if robot.config is not None else {})
        unknown = sorted(set(cfg) - names)
        if unknown:
            raise ValueError(f"sim: unknown key(s) {unknown} in the robot config; known: {sorted(names)}")
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ValueError(f"unknown simulation option(s) {unknown}; known: {sorted(names)}")
        cfg.update(overrides)
        for k in ("contact_solimp",):
            if k in cfg:
                cfg[k] = tuple(cfg[k])
        opts = cls(**cfg)
        if not 0 < opts.timestep <= 0.001 + 1e-12:
            raise ValueError(f"timestep: {opts.timestep} s, must be in (0, 0.001] s")
        if opts.fall_height < 0:
            raise ValueError(f"fall_height: {opts.fall_height} m must be ≥ 0")
        return opts

    @property
    def solref(self) -> tuple[float, float]:
        return (max(self.contact_timeconst, 2.0 * self.timestep), self.contact_dampratio)
