"""Robot description: the Pinocchio model plus everything robot-specific from a config file.

A robot is one TOML file in ``controller/robots/`` (docs/adding_a_robot.md). The algorithm code only sees
:class:`Robot` and :class:`EffectorConfig`; no robot name appears anywhere else.

Conventions (``docs/conventions.md``): Pinocchio configuration layout
``q = [x y z, qx qy qz qw, joints…]`` (nq), tangent ``v`` with the base twist in the base frame
(nv = 6 + n). Joint arrays of length n are in Pinocchio joint order (``Robot.joint_names``).
"""

from __future__ import annotations

import importlib.metadata
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from seiko_teleop.controller.robot_config import (  # noqa: F401 - the config types are part of this module's API
    ROBOTS_DIR,
    CommandConfig,
    ContactControlConfig,
    ControllerConfig,
    EffectorConfig,
    RobotConfig,
    RobotConfigError,
    config_path,
    match,
    parse_config,
    read_config,
)
from seiko_teleop.controller.robots import DEFAULT_ROBOT


@dataclass
class Robot:
    """A robot model ready for SEIKO: Pinocchio model, limits, stiffness and effectors."""

    name: str
    model: pin.Model
    urdf_path: Path
    package_dir: Path                 # directory that resolves ``package://`` URIs
    joint_names: list[str]
    stiffness: np.ndarray             # (n,) N·m/rad
    position_lower: np.ndarray        # (n,) rad, with margins
    position_upper: np.ndarray        # (n,) rad, with margins
    velocity_limit: np.ndarray        # (n,) rad/s, ratio applied
    torque_limit: np.ndarray          # (n,) N·m, retargeting ratio applied
    effort_limit: np.ndarray          # (n,) N·m, URDF effort or the config's [joints.effort] override
    controller_torque_ratio: float
    torque_weight: np.ndarray         # (n,)
    q_default: np.ndarray             # (nq,) default posture, soles on z = 0, centred on the origin
    effectors: dict[str, EffectorConfig]
    frame_ids: dict[str, int]
    commands: CommandConfig
    control: ControllerConfig
    posture_weight: float
    posture_velocity_weight: float
    posture_clamp: float
    base_weight: float
    dt: float
    startup_ramp: float
    config: RobotConfig = field(repr=False, default=None)   # the typed config file ([sim], [plant] tables too)
    srdf_path: Path | None = None     # the SRDF the config names (None: sim/urdf.py looks next to the URDF)
    damping: np.ndarray | None = None  # (n,) N·m·s/rad, servo derivative gain ([joints.damping]); None: the simulator's
    raw: dict = field(repr=False, default_factory=dict)   # the source dictionary (tests edit a copy); read by no code

    @property
    def n(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)

    @property
    def nq(self) -> int:
        return self.model.nq

    @property
    def nv(self) -> int:
        return self.model.nv

    @property
    def effector_names(self) -> list[str]:
        return list(self.effectors)

    @property
    def total_mass(self) -> float:
        """kg, sum of the link masses of the model."""
        return float(sum(inertia.mass for inertia in self.model.inertias))

    def wrench_slices(self) -> dict[str, slice]:
        """Slices of each effector in the stacked wrench vector (config order)."""
        out, i = {}, 0
        for e in self.effectors.values():
            out[e.name] = slice(i, i + e.size)
            i += e.size
        return out

    @property
    def wrench_size(self) -> int:
        return sum(e.size for e in self.effectors.values())

    def joints_q(self, q: np.ndarray) -> np.ndarray:
        """Joint positions (n,) from a configuration (nq,)."""
        return q[7:]

    def effector(self, name: str) -> EffectorConfig:
        """The effector called ``name``; ``KeyError`` naming the known ones otherwise."""
        try:
            return self.effectors[name]
        except KeyError:
            raise KeyError(f"unknown effector {name!r}; known: {', '.join(self.effectors)}") from None


def share_dir(distribution: str) -> Path:
    """The ``share/<distribution>`` directory of an installed cmeel distribution."""
    dist = importlib.metadata.distribution(distribution)
    for f in dist.files or []:
        parts = f.parts
        if "share" in parts and distribution in parts:
            i = parts.index("share")
            if i + 1 < len(parts) and parts[i + 1] == distribution:
                return Path(dist.locate_file(Path(*parts[: i + 2])))
    raise FileNotFoundError(f"no share/{distribution} directory in the installed distribution")


def _effort(urdf_effort: np.ndarray, table: dict, joint_names: list[str]) -> np.ndarray:
    """N·m per joint: the ``[joints.effort]`` override where a pattern matches, else the URDF's.

    The one effort table of the robot: the retargeting's and the controller's torque bounds and the
    simulator's servo force range all derive from it."""
    out = np.array([float(match(table, j, "joints.effort", float(e))) for j, e in zip(joint_names, urdf_effort)])
    bad = [joint_names[i] for i in np.flatnonzero(~(np.isfinite(out) & (out > 0)))]
    if bad:
        raise RobotConfigError(f"joints.effort: must be a finite number > 0 N·m, not for {bad}")
    return out


def load_robot(name_or_path: str | Path = DEFAULT_ROBOT) -> Robot:
    """Load a robot from a config file path or the name of a shipped config (``controller/robots/``)."""
    path = config_path(name_or_path)
    with open(path, "rb") as f:
        cfg = tomllib.load(f)
    return build_robot(parse_config(cfg), raw=cfg)


def robot_from_config(cfg: dict) -> Robot:
    """Build a :class:`Robot` from a parsed config dictionary."""
    return build_robot(parse_config(cfg), raw=cfg)


def build_robot(config: RobotConfig, raw: dict | None = None) -> Robot:
    """The Pinocchio model and every per-joint array of a typed config."""
    mcfg = config.model
    pkg = share_dir(mcfg.distribution)
    urdf_path = pkg / mcfg.urdf
    model = pin.buildModelFromUrdf(str(urdf_path), pin.JointModelFreeFlyer())

    for extra in mcfg.extra_frames:
        if not model.existFrame(extra.parent_frame):
            raise RobotConfigError(f"model.extra_frames.parent_frame: unknown frame {extra.parent_frame!r}")
        parent = model.frames[model.getFrameId(extra.parent_frame)]
        offset = pin.SE3(np.eye(3), np.asarray(extra.translation, float))
        model.addFrame(pin.Frame(extra.name, parent.parentJoint, model.getFrameId(extra.parent_frame),
                                 parent.placement * offset, pin.FrameType.OP_FRAME))

    joint_names = [model.names[j] for j in range(2, model.njoints)]
    jt = config.joints
    n = len(joint_names)
    idx_q = np.array([model.joints[j].idx_q for j in range(2, model.njoints)])
    idx_v = np.array([model.joints[j].idx_v for j in range(2, model.njoints)])
    assert np.all(idx_q == np.arange(7, 7 + n)) and np.all(idx_v == np.arange(6, 6 + n))

    def per_joint(table: dict, key: str, default=None) -> np.ndarray:
        return np.array([float(match(table, j, f"joints.{key}", default)) for j in joint_names])

    stiffness = per_joint(jt.stiffness, "stiffness")
    margin = per_joint(jt.position_margin, "position_margin")
    torque_weight = per_joint(jt.torque_weight, "torque_weight")
    default = per_joint(jt.default_position, "default_position", 0.0)
    damping = per_joint(jt.damping, "damping") if jt.damping else None

    lower = model.lowerPositionLimit[7:] + margin
    upper = model.upperPositionLimit[7:] - margin
    if np.any(lower > upper):
        bad = [joint_names[i] for i in np.flatnonzero(lower > upper)]
        raise RobotConfigError(f"joints.position_margin: empty range for {bad}")
    if np.any(default < lower - 1e-9) or np.any(default > upper + 1e-9):
        bad = [joint_names[i] for i in np.flatnonzero((default < lower) | (default > upper))]
        raise RobotConfigError(f"joints.default_position: outside the limits for {bad}")
    effort = _effort(model.effortLimit[6:], jt.effort, joint_names)

    frame_ids: dict[str, int] = {}
    for name, e in config.effectors.items():
        if not model.existFrame(e.frame):
            raise RobotConfigError(f"effectors[{name}].frame: unknown frame {e.frame!r}")
        frame_ids[name] = model.getFrameId(e.frame)

    q_default = pin.neutral(model)
    q_default[7:] = default
    q_default = place_on_floor(model, q_default, [frame_ids[e.name] for e in config.effectors.values() if e.support])

    return Robot(
        name=config.name, model=model, urdf_path=urdf_path, package_dir=pkg.parent,
        joint_names=joint_names, stiffness=stiffness, position_lower=lower, position_upper=upper,
        velocity_limit=config.velocity_ratio * model.velocityLimit[6:].copy(),
        torque_limit=config.torque_ratio * effort, effort_limit=effort,
        controller_torque_ratio=config.controller_torque_ratio,
        torque_weight=torque_weight, q_default=q_default, effectors=dict(config.effectors), frame_ids=frame_ids,
        commands=config.commands, control=config.control, posture_weight=config.posture_weight,
        posture_velocity_weight=config.posture_velocity_weight, posture_clamp=config.posture_clamp,
        base_weight=config.base_weight, dt=config.dt, startup_ramp=config.startup_ramp, config=config,
        srdf_path=pkg / mcfg.srdf if mcfg.srdf else None, damping=damping, raw=raw if raw is not None else {},
    )


def place_on_floor(model: pin.Model, q: np.ndarray, support_frames: list[int]) -> np.ndarray:
    """Shift the base so the support frames sit on z = 0, centred on the world origin in x, y."""
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    if support_frames:
        mid = np.mean([data.oMf[f].translation for f in support_frames], axis=0)
        q = q.copy()
        q[0:3] -= mid
    return q
