"""What a scenario may ask of the simulated world: environment objects, disturbances, model errors.

Validated with pydantic: unknown keys, wrong lengths, NaN / inf, booleans or strings given for a
number are rejected with the key named (``force.1: Input should be a finite number``). Positions,
normals and forces are in the world frame (docs/conventions.md), in m, N and N·m.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

Real = Annotated[float, Field(strict=True, allow_inf_nan=False)]             # a finite number
Positive = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0)]   # a finite number > 0
NonNegative = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0)]  # a finite number ≥ 0
Vec3 = tuple[Real, Real, Real]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Wall(_Strict):
    """An infinite-height vertical-or-not plane surface: a point on it and its normal toward the robot."""

    type: Literal["wall"]
    position: Vec3                                      # m, world: a point of the face toward the robot
    normal: Vec3                                        # world, toward the robot (normalised by the world builder)
    size: tuple[Positive, Positive] = (2.0, 2.0)        # m, extent along the wall (width, height)
    thickness: Positive = 0.05                          # m
    friction: Positive = 0.8                            # Coulomb coefficient

    @field_validator("normal")
    @classmethod
    def _unit(cls, v):
        if np.linalg.norm(v) < 1e-6:
            raise ValueError("normal must not be zero")
        return v


class Box(_Strict):
    """A box: full edge lengths, centre and roll-pitch-yaw (a table, an inclined board, a step)."""

    type: Literal["box"]
    size: tuple[Positive, Positive, Positive]           # m, full edge lengths
    position: Vec3                                      # m, world, centre
    rpy: Vec3 = (0.0, 0.0, 0.0)                         # rad
    friction: Positive = 0.8


WorldObject = Annotated[Wall | Box, Field(discriminator="type")]


class Disturbance(_Strict):
    """An external wrench on a named robot body (world frame), for ``duration`` s."""

    body: str
    force: Vec3 = (0.0, 0.0, 0.0)                       # N, world
    torque: Vec3 = (0.0, 0.0, 0.0)                      # N·m, world
    duration: Positive                                  # s


class Payload(_Strict):
    """An unmodelled point mass (kg) rigidly attached to an effector's body: at its contact point
    (``at: contact``, the default) or at the origin of the body that carries it (``at: wrist``: for a
    hand, the last arm joint's axis, as a held load sits in the palm rather than at the ball's tip)."""

    effector: str
    mass: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0)]   # kg, 0 allowed (a grid's 0 kg column)
    at: Literal["contact", "wrist"] = "contact"


class Noise(_Strict):
    """One sensor channel's error: ``reading = LP(true + n) + bias`` with ``n ~ N(0, std²)`` drawn
    per component and per reading (seeded), ``LP`` a first-order low-pass at ``cutoff_hz`` (none if
    None), started at the true value on reset. Behind a low-pass the noise's std is
    ``std·sqrt((1 − a)/(1 + a))``, ``a = exp(−2π·cutoff_hz·Δt)`` with Δt the time between readings.
    Units are the channel's (N, N·m, rad/s, rad)."""

    std: NonNegative = 0.0
    bias: Real | tuple[Real, ...] = 0.0                 # one value for every component, or one per component
    cutoff_hz: Positive | None = None


class SensorNoise(_Strict):
    """Per channel, in the frame each reading is reported in (:mod:`sim.sensors`)."""

    foot_force: Noise = Noise()                         # N, sole wrench [fx fy fz] (3 components)
    foot_torque: Noise = Noise()                        # N·m, sole wrench [τx τy τz] (3)
    hand_force: Noise = Noise()                         # N, hand contact force (3)
    joint_torque: Noise = Noise()                       # N·m, every joint (n; bias: one value or n)
    gyro: Noise = Noise()                               # rad/s, base frame (3)
    #: rad, a rotation vector in the base frame: q_read = q ⊗ exp(bias + n); no low-pass (cutoff_hz ignored)
    orientation: Noise = Noise()


class ModelError(_Strict):
    """How the simulated robot (the plant) differs from the controller's model.

    ``preset`` names a ``[plant.presets.<name>]`` table of the robot config (``ideal``, ``realistic``
    in the shipped configs); the other keys given here override that preset's
    (see :func:`sim.plant.resolve_model_error`).
    Joint and link tables map glob patterns (``"leg_*"``) to values, the first matching pattern wins;
    a pattern that matches nothing is an error."""

    preset: str | None = None
    payload: Payload | None = None
    mass_scale: Positive = 1.0                          # every link mass and inertia × this
    link_mass_scale: dict[str, Positive] = {}           # link pattern -> mass and inertia × this (after mass_scale)
    com_offset: dict[str, Vec3] = {}                    # link -> m, shift of its centre of mass (link body frame)
    stiffness_scale: Positive = 1.0                     # every joint servo stiffness × this
    #: joint pattern -> servo stiffness × this (after stiffness_scale)
    joint_stiffness_scale: dict[str, Positive] = {}
    #: s, servo damping kv = kp · this (replaces SimOptions.servo_damping_time when given)
    servo_damping_time: Positive | None = None
    backlash: dict[str, NonNegative] = {}               # joint pattern -> rad, total dead band of the servo error
    #: Hz, first-order low-pass of every servo target at the physics rate (the robot's command filter)
    command_cutoff_hz: Positive | None = None
    sensor_noise: SensorNoise | None = None
    seed: Annotated[int, Field(strict=True, ge=0)] = 0  # sensor-noise generator seed (reset restarts it)
