"""What a scenario may ask of the simulated world: environment objects, disturbances, model errors.

Validated with pydantic (unknown keys and bad values are rejected with the key named). Positions,
normals and forces are in the world frame (docs/conventions.md), in m, N and N·m.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

Vec3 = tuple[float, float, float]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _finite(v):
    if not np.all(np.isfinite(np.asarray(v, float))):
        raise ValueError("must be finite")
    return v


class Wall(_Strict):
    """An infinite-height vertical-or-not plane surface: a point on it and its normal toward the robot."""

    type: Literal["wall"]
    position: Vec3
    normal: Vec3
    size: tuple[float, float] = (2.0, 2.0)   # m, extent along the wall (width, height)
    thickness: float = Field(0.05, gt=0)
    friction: float = Field(0.8, gt=0)

    _fin = field_validator("position", "normal", "size")(_finite)

    @field_validator("normal")
    @classmethod
    def _unit(cls, v):
        if np.linalg.norm(v) < 1e-6:
            raise ValueError("normal must not be zero")
        return v


class Box(_Strict):
    """A box: full edge lengths, centre and roll-pitch-yaw (a table, an inclined board, a step)."""

    type: Literal["box"]
    size: tuple[float, float, float]
    position: Vec3
    rpy: Vec3 = (0.0, 0.0, 0.0)
    friction: float = Field(0.8, gt=0)

    _fin = field_validator("position", "rpy")(_finite)

    @field_validator("size")
    @classmethod
    def _positive(cls, v):
        if not all(np.isfinite(x) and x > 0 for x in v):
            raise ValueError("every edge length must be a finite number > 0 m")
        return v


WorldObject = Annotated[Wall | Box, Field(discriminator="type")]


class Disturbance(_Strict):
    """An external wrench on a named robot body (world frame), for ``duration`` s."""

    body: str
    force: Vec3 = (0.0, 0.0, 0.0)
    torque: Vec3 = (0.0, 0.0, 0.0)
    duration: float = Field(gt=0)

    _fin = field_validator("force", "torque")(_finite)


class Payload(_Strict):
    """An unmodelled point mass (kg) rigidly attached at an effector's contact point."""

    effector: str
    mass: float = Field(gt=0)


class ModelError(_Strict):
    """How the simulated robot differs from the controller's model."""

    payload: Payload | None = None
    mass_scale: float = Field(1.0, gt=0)        # every link mass × this
    stiffness_scale: float = Field(1.0, gt=0)   # every joint servo stiffness × this
