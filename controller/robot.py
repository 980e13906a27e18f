"""Robot description: the Pinocchio model plus everything robot-specific from a config file.

A robot is one TOML file (see ``controller/robots/talos.toml``). The algorithm code only sees
:class:`Robot` and :class:`EffectorConfig`; no robot name appears anywhere else.

Conventions (``docs/conventions.md``): Pinocchio configuration layout
``q = [x y z, qx qy qz qw, joints…]`` (nq), tangent ``v`` with the base twist in the base frame
(nv = 6 + n). Joint arrays of length n are in Pinocchio joint order (``Robot.joint_names``).
"""

from __future__ import annotations

import fnmatch
import importlib.metadata
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import pinocchio as pin

ROBOTS_DIR = Path(__file__).parent / "robots"


class RobotConfigError(ValueError):
    """The robot config file is malformed; the message names the key."""


@dataclass(frozen=True)
class EffectorConfig:
    """One effector that can be free or in contact.

    ``kind == "plane"``: the contact wrench is ``[fx fy fz τx τy τz]`` in the effector frame about its
    origin (N, N·m). ``kind == "point"``: the contact force ``[fx fy fz]`` is expressed in a world-fixed
    contact frame whose z axis is the surface normal (N). Both are applied *by the environment on the
    robot*, so a supporting normal force is positive.
    """

    name: str
    frame: str
    kind: Literal["plane", "point"]
    support: bool
    friction: float
    normal_force_min: float          # N, minimum once loaded
    normal_force_max: float          # N
    force_rate: float                # N/s, per force component
    torque_rate: float               # N·m/s, per torque component (plane only)
    sole_half_size: tuple[float, float]  # m (plane only)
    cop_half_size: tuple[float, float]   # m (plane only)
    pose_weight: tuple[float, float]     # [position, orientation]
    pose_clamp: tuple[float, float]      # m, rad
    wrench_weight_shape: tuple[float, ...]
    wrench_weight_enabled: float
    wrench_weight_disabling: float
    wrench_weight_push: float
    contact_radius: float            # m (point only; simulator sphere)
    ft_sensor_frame: str

    @property
    def size(self) -> int:
        """Dimension of the contact wrench: 6 for a plane, 3 for a point."""
        return 6 if self.kind == "plane" else 3

    @property
    def rate_limits(self) -> np.ndarray:
        """Per-component bound on the wrench rate (N/s, N·m/s)."""
        if self.kind == "plane":
            return np.array([self.force_rate] * 3 + [self.torque_rate] * 3)
        return np.full(3, self.force_rate)


@dataclass(frozen=True)
class CommandConfig:
    clamp_radius: tuple[float, float]
    cutoff_hz: float
    max_velocity: tuple[float, float]
    max_acceleration: tuple[float, float]
    push_force_rate: float
    push_force_clamp: float
    velocity_timeout: float


@dataclass(frozen=True)
class ContactControlConfig:
    """Controller parameters of one contact kind (plane or point)."""

    wrench_weight: float
    pose_weight: tuple[float, float]
    admittance_deadband: tuple[float, float]
    admittance_gain: tuple[float, float]
    admittance_max: tuple[float, float]
    baseline_gain: tuple[float, float]
    baseline_spring: float


@dataclass(frozen=True)
class ControllerConfig:
    """SEIKO Controller parameters (robot-specific tuning)."""

    gain_p: float
    gain_d: float
    complementary_cutoff_hz: float
    derivative_cutoff_hz: float
    torque_filter_hz: float
    weight_base: float
    weight_command_rate: float
    weight_command_offset: float
    max_command_offset: float
    torque_low_margin: float
    torque_margin: float
    torque_recovery_rate: float
    init_iterations: int
    plane: ContactControlConfig
    point: ContactControlConfig
    #: the joint command after a reset: ``"posture"`` θ = q^d (the servos start at the posture, the
    #: joints sag by K⁻¹τ until the controller has wound its offset up), ``"flexible"`` θ = q^d + K⁻¹τ^d
    #: (the command that holds q^d under the retargeted wrenches: needed where K is soft, e.g. G1)
    initial_command: Literal["posture", "flexible"] = "posture"

    def for_kind(self, kind: str) -> ContactControlConfig:
        return self.plane if kind == "plane" else self.point


def _controller_config(c: dict) -> ControllerConfig:
    kinds = {}
    for kind in ("plane", "point"):
        k = _req(c, kind, "controller")
        kinds[kind] = ContactControlConfig(**{f: (tuple(v) if isinstance(v, list) else float(v)) for f, v in k.items()})
    scalars = {f: v for f, v in c.items() if f not in ("plane", "point")}
    scalars["init_iterations"] = int(scalars.get("init_iterations", 3))
    if scalars.get("initial_command", "posture") not in ("posture", "flexible"):
        raise RobotConfigError(f"controller.initial_command: {scalars['initial_command']!r} is not 'posture' or 'flexible'")
    try:
        return ControllerConfig(**scalars, **kinds)
    except TypeError as err:
        raise RobotConfigError(f"controller: {err}") from None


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
    raw: dict = field(repr=False, default_factory=dict)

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


def _match(table: dict, joint: str, key: str, default=None):
    for pattern, value in table.items():
        if fnmatch.fnmatchcase(joint, pattern):
            return value
    if default is None:
        raise RobotConfigError(f"{key}: no pattern matches joint {joint!r}")
    return default


def _effort(urdf_effort: np.ndarray, table: dict, joint_names: list[str]) -> np.ndarray:
    """N·m per joint: the ``[joints.effort]`` override where a pattern matches, else the URDF's.

    The one effort table of the robot: the retargeting's and the controller's torque bounds and the
    simulator's servo force range all derive from it."""
    out = np.array([float(_match(table, j, "joints.effort", float(e))) for j, e in zip(joint_names, urdf_effort)])
    bad = [joint_names[i] for i in np.flatnonzero(~(np.isfinite(out) & (out > 0)))]
    if bad:
        raise RobotConfigError(f"joints.effort: must be a finite number > 0 N·m, not for {bad}")
    return out


def _req(table: dict, key: str, where: str):
    if key not in table:
        raise RobotConfigError(f"{where + '.' if where else ''}{key}: missing")
    return table[key]


def load_robot(name_or_path: str | Path = "talos") -> Robot:
    """Load a robot from a config file path or the name of a shipped config (``talos``)."""
    path = Path(name_or_path)
    if not path.suffix:
        path = ROBOTS_DIR / f"{name_or_path}.toml"
    if not path.exists():
        shipped = ", ".join(sorted(p.stem for p in ROBOTS_DIR.glob("*.toml")))
        raise FileNotFoundError(f"robot config {str(name_or_path)!r} not found (shipped: {shipped})")
    with open(path, "rb") as f:
        cfg = tomllib.load(f)
    return robot_from_config(cfg)


def robot_from_config(cfg: dict) -> Robot:
    """Build a :class:`Robot` from a parsed config dictionary."""
    mcfg = _req(cfg, "model", "")
    pkg = share_dir(_req(mcfg, "distribution", "model"))
    urdf_path = pkg / _req(mcfg, "urdf", "model")
    model = pin.buildModelFromUrdf(str(urdf_path), pin.JointModelFreeFlyer())

    for extra in mcfg.get("extra_frames", []):
        parent_name = _req(extra, "parent_frame", "model.extra_frames")
        if not model.existFrame(parent_name):
            raise RobotConfigError(f"model.extra_frames.parent_frame: unknown frame {parent_name!r}")
        parent = model.frames[model.getFrameId(parent_name)]
        offset = pin.SE3(np.eye(3), np.asarray(extra.get("translation", [0, 0, 0]), float))
        model.addFrame(
            pin.Frame(_req(extra, "name", "model.extra_frames"), parent.parentJoint, model.getFrameId(parent_name),
                      parent.placement * offset, pin.FrameType.OP_FRAME)
        )

    joint_names = [model.names[j] for j in range(2, model.njoints)]
    jcfg = _req(cfg, "joints", "")
    lim = _req(cfg, "limits", "")
    n = len(joint_names)
    idx_q = np.array([model.joints[j].idx_q for j in range(2, model.njoints)])
    idx_v = np.array([model.joints[j].idx_v for j in range(2, model.njoints)])
    assert np.all(idx_q == np.arange(7, 7 + n)) and np.all(idx_v == np.arange(6, 6 + n))

    def per_joint(key: str) -> np.ndarray:
        table = _req(jcfg, key, "joints")
        return np.array([float(_match(table, j, f"joints.{key}")) for j in joint_names])

    stiffness = per_joint("stiffness")
    margin = per_joint("position_margin")
    torque_weight = per_joint("torque_weight")
    default = np.array([float(_match(jcfg.get("default_position", {}), j, "", 0.0)) for j in joint_names])

    lower = model.lowerPositionLimit[7:] + margin
    upper = model.upperPositionLimit[7:] - margin
    if np.any(lower > upper):
        bad = [joint_names[i] for i in np.flatnonzero(lower > upper)]
        raise RobotConfigError(f"joints.position_margin: empty range for {bad}")
    if np.any(default < lower - 1e-9) or np.any(default > upper + 1e-9):
        bad = [joint_names[i] for i in np.flatnonzero((default < lower) | (default > upper))]
        raise RobotConfigError(f"joints.default_position: outside the limits for {bad}")
    effort = _effort(model.effortLimit[6:], jcfg.get("effort", {}), joint_names)

    effectors: dict[str, EffectorConfig] = {}
    frame_ids: dict[str, int] = {}
    for e in _req(cfg, "effectors", ""):
        name = _req(e, "name", "effectors")
        kind = _req(e, "kind", f"effectors[{name}]")
        if kind not in ("plane", "point"):
            raise RobotConfigError(f"effectors[{name}].kind: {kind!r} is not 'plane' or 'point'")
        frame = _req(e, "frame", f"effectors[{name}]")
        if not model.existFrame(frame):
            raise RobotConfigError(f"effectors[{name}].frame: unknown frame {frame!r}")
        size = 6 if kind == "plane" else 3
        shape = tuple(float(x) for x in _req(e, "wrench_weight_shape", f"effectors[{name}]"))
        if len(shape) != size:
            raise RobotConfigError(f"effectors[{name}].wrench_weight_shape: needs {size} values")
        bounds = _req(e, "normal_force", f"effectors[{name}]")
        if len(bounds) != 2:
            raise RobotConfigError(f"effectors[{name}].normal_force: needs [min, max] (2 numbers)")
        fmin, fmax = (float(x) for x in bounds)
        effectors[name] = EffectorConfig(
            name=name, frame=frame, kind=kind, support=bool(e.get("support", kind == "plane")),
            friction=float(_req(e, "friction", f"effectors[{name}]")),
            normal_force_min=fmin, normal_force_max=fmax,
            force_rate=float(_req(e, "force_rate", f"effectors[{name}]")),
            torque_rate=float(e.get("torque_rate", 0.0)),
            sole_half_size=tuple(e.get("sole_half_size", (0.0, 0.0))),
            cop_half_size=tuple(e.get("cop_half_size", (0.0, 0.0))),
            pose_weight=tuple(_req(e, "pose_weight", f"effectors[{name}]")),
            pose_clamp=tuple(_req(e, "pose_clamp", f"effectors[{name}]")),
            wrench_weight_shape=shape,
            wrench_weight_enabled=float(_req(e, "wrench_weight_enabled", f"effectors[{name}]")),
            wrench_weight_disabling=float(_req(e, "wrench_weight_disabling", f"effectors[{name}]")),
            wrench_weight_push=float(_req(e, "wrench_weight_push", f"effectors[{name}]")),
            contact_radius=float(e.get("contact_radius", 0.0)),
            ft_sensor_frame=str(e.get("ft_sensor_frame", frame)),
        )
        frame_ids[name] = model.getFrameId(frame)

    c = _req(cfg, "commands", "")
    posture = _req(cfg, "posture", "")
    timing = _req(cfg, "timing", "")
    commands = CommandConfig(
        clamp_radius=tuple(_req(c, "clamp_radius", "commands")), cutoff_hz=float(_req(c, "cutoff_hz", "commands")),
        max_velocity=tuple(_req(c, "max_velocity", "commands")),
        max_acceleration=tuple(_req(c, "max_acceleration", "commands")),
        push_force_rate=float(_req(c, "push_force_rate", "commands")),
        push_force_clamp=float(_req(c, "push_force_clamp", "commands")),
        velocity_timeout=float(_req(c, "velocity_timeout", "commands")),
    )
    scalars = dict(
        velocity_limit=float(_req(lim, "velocity_ratio", "limits")) * model.velocityLimit[6:].copy(),
        torque_limit=float(_req(lim, "torque_ratio", "limits")) * effort,
        posture_weight=float(_req(posture, "weight", "posture")),
        posture_velocity_weight=float(_req(posture, "velocity_weight", "posture")),
        posture_clamp=float(_req(posture, "clamp", "posture")),
        base_weight=float(_req(posture, "base_weight", "posture")),
        dt=float(_req(timing, "dt", "timing")), startup_ramp=float(_req(timing, "startup_ramp", "timing")),
    )

    q_default = pin.neutral(model)
    q_default[7:] = default
    q_default = place_on_floor(model, q_default, [frame_ids[e.name] for e in effectors.values() if e.support])

    return Robot(
        name=str(cfg.get("name", "robot")), model=model, urdf_path=urdf_path, package_dir=pkg.parent,
        joint_names=joint_names, stiffness=stiffness, position_lower=lower, position_upper=upper,
        effort_limit=effort,
        controller_torque_ratio=float(lim.get("controller_torque_ratio", 0.75)),
        torque_weight=torque_weight, q_default=q_default, effectors=effectors, frame_ids=frame_ids,
        commands=commands, control=_controller_config(_req(cfg, "controller", "")), raw=cfg, **scalars,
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
