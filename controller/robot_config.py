"""The robot config file (TOML), parsed once into typed tables: :func:`read_config` / :func:`parse_config`.

Everything robot-specific is one file (``controller/robots/<name>.toml``, format in
docs/adding_a_robot.md). This module reads it without building the Pinocchio model, so scenario
validation (:class:`server.scenario_checks.RobotInfo`) and the model builder
(:func:`controller.robot.robot_from_config`) share one parse. Per-joint tables stay glob tables
(``"leg_*" = 5000.0``, the first matching pattern wins) until the joints are known. The ``[sim]`` and
``[plant]`` tables belong to the simulator, which validates them (``sim/options.py``, ``sim/plant.py``);
they are carried here as read. A malformed file raises :class:`RobotConfigError` naming the key.
"""

from __future__ import annotations

import fnmatch
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from seiko_teleop.controller.errors import SeikoError

ROBOTS_DIR = Path(__file__).parent / "robots"
FORCE_SOURCES = ("ft", "joint_torques")


class RobotConfigError(SeikoError, ValueError):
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
    force_source: str = "ft"         # "ft" (a force sensor) or "joint_torques" (controller/torque_force.py)
    force_joints: tuple[str, ...] = ()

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
    #: (the command that holds q^d under the retargeted wrenches: needed where K is soft)
    initial_command: Literal["posture", "flexible"] = "posture"

    def for_kind(self, kind: str) -> ContactControlConfig:
        return self.plane if kind == "plane" else self.point


@dataclass(frozen=True)
class ExtraFrame:
    """A frame the URDF lacks: ``translation`` (m) in the existing frame ``parent_frame``."""

    name: str
    parent_frame: str
    translation: tuple[float, float, float]


@dataclass(frozen=True)
class ModelConfig:
    distribution: str                # the installed (cmeel) distribution holding the files
    urdf: str                        # path inside its share/<distribution> directory
    srdf: str | None                 # same; None: looked up next to the URDF (sim/urdf.py)
    extra_frames: tuple[ExtraFrame, ...]


@dataclass(frozen=True)
class JointTables:
    """Glob tables ``pattern -> value`` per joint quantity (first match wins)."""

    stiffness: dict[str, float]          # N·m/rad
    position_margin: dict[str, float]    # rad
    torque_weight: dict[str, float]
    damping: dict[str, float]            # N·m·s/rad, servo derivative gain ({}: the simulator's default)
    effort: dict[str, float]             # N·m, overrides of the URDF effort
    default_position: dict[str, float]   # rad (unlisted joints: 0)


@dataclass(frozen=True)
class RobotConfig:
    """A whole robot config file, typed."""

    name: str
    model: ModelConfig
    joints: JointTables
    velocity_ratio: float
    torque_ratio: float
    controller_torque_ratio: float
    posture_weight: float
    posture_velocity_weight: float
    posture_clamp: float
    base_weight: float
    effectors: dict[str, EffectorConfig]
    commands: CommandConfig
    control: ControllerConfig
    dt: float
    startup_ramp: float
    sim: dict = field(default_factory=dict)     # [sim]: validated by sim.options.SimOptions.from_robot
    plant: dict = field(default_factory=dict)   # [plant]: validated by sim.plant.plant_presets
    path: Path | None = None                    # the file it was read from


def config_path(name_or_path: str | Path) -> Path:
    """The file of a robot: a path, or the name of a shipped config (``controller/robots/NAME.toml``)."""
    path = Path(name_or_path)
    if not path.suffix:
        path = ROBOTS_DIR / f"{name_or_path}.toml"
    if not path.exists():
        raise FileNotFoundError(f"robot config {str(name_or_path)!r} not found (shipped: {', '.join(shipped())})")
    return path


def shipped() -> list[str]:
    """Names of the shipped robot configs."""
    return sorted(p.stem for p in ROBOTS_DIR.glob("*.toml"))


def read_config(name_or_path: str | Path) -> RobotConfig:
    """Read and type a robot config file (no model is built)."""
    path = config_path(name_or_path)
    with open(path, "rb") as f:
        try:
            cfg = tomllib.load(f)
        except tomllib.TOMLDecodeError as exc:
            raise RobotConfigError(f"{path}: invalid TOML: {exc}") from None
    out = parse_config(cfg)
    return RobotConfig(**{**out.__dict__, "path": path})


def _req(table: dict, key: str, where: str):
    if not isinstance(table, dict) or key not in table:
        raise RobotConfigError(f"{where + '.' if where else ''}{key}: missing")
    return table[key]


def _number(table: dict, key: str, where: str, default=None) -> float:
    value = table.get(key, default) if default is not None else _req(table, key, where)
    try:
        return float(value)
    except (TypeError, ValueError):
        raise RobotConfigError(f"{where}.{key}: a number, got {value!r}") from None


def _numbers(table: dict, key: str, where: str, n: int, default=None) -> tuple[float, ...]:
    value = table.get(key, default) if default is not None else _req(table, key, where)
    try:
        out = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise RobotConfigError(f"{where}.{key}: {n} numbers, got {value!r}") from None
    if len(out) != n:
        raise RobotConfigError(f"{where}.{key}: needs {n} values, got {len(out)}")
    return out


def match(table: dict, joint: str, key: str, default=None):
    """The value of the first pattern of ``table`` matching ``joint``; ``default`` or an error if none."""
    for pattern, value in table.items():
        if fnmatch.fnmatchcase(joint, pattern):
            return value
    if default is None:
        raise RobotConfigError(f"{key}: no pattern matches joint {joint!r}")
    return default


def _effector(e: dict) -> EffectorConfig:
    name = _req(e, "name", "effectors")
    where = f"effectors[{name}]"
    kind = _req(e, "kind", where)
    if kind not in ("plane", "point"):
        raise RobotConfigError(f"{where}.kind: {kind!r} is not 'plane' or 'point'")
    size = 6 if kind == "plane" else 3
    shape = tuple(float(x) for x in _req(e, "wrench_weight_shape", where))
    if len(shape) != size:
        raise RobotConfigError(f"{where}.wrench_weight_shape: needs {size} values")
    bounds = _req(e, "normal_force", where)
    if not isinstance(bounds, list) or len(bounds) != 2:
        raise RobotConfigError(f"{where}.normal_force: needs [min, max] (2 numbers)")
    source = e.get("force_source", "ft")
    if source not in FORCE_SOURCES:
        raise RobotConfigError(f"{where}.force_source: {source!r} is not one of {', '.join(FORCE_SOURCES)}")
    joints = e.get("force_joints")
    if source == "joint_torques" and (not isinstance(joints, list) or not all(isinstance(j, str) for j in joints)):
        raise RobotConfigError(f"{where}.force_joints: a list of joint names is required")
    if source != "joint_torques" and joints is not None:
        raise RobotConfigError(f"{where}.force_joints: only with force_source = 'joint_torques'")
    frame = _req(e, "frame", where)
    return EffectorConfig(
        name=name, frame=frame, kind=kind, support=bool(e.get("support", kind == "plane")),
        friction=_number(e, "friction", where),
        normal_force_min=float(bounds[0]), normal_force_max=float(bounds[1]),
        force_rate=_number(e, "force_rate", where), torque_rate=_number(e, "torque_rate", where, 0.0),
        sole_half_size=_numbers(e, "sole_half_size", where, 2, (0.0, 0.0)),
        cop_half_size=_numbers(e, "cop_half_size", where, 2, (0.0, 0.0)),
        pose_weight=_numbers(e, "pose_weight", where, 2), pose_clamp=_numbers(e, "pose_clamp", where, 2),
        wrench_weight_shape=shape,
        wrench_weight_enabled=_number(e, "wrench_weight_enabled", where),
        wrench_weight_disabling=_number(e, "wrench_weight_disabling", where),
        wrench_weight_push=_number(e, "wrench_weight_push", where),
        contact_radius=_number(e, "contact_radius", where, 0.0),
        ft_sensor_frame=str(e.get("ft_sensor_frame", frame)), force_source=source,
        force_joints=tuple(joints or ()),
    )


def _controller(c: dict) -> ControllerConfig:
    kinds = {}
    for kind in ("plane", "point"):
        k = _req(c, kind, "controller")
        kinds[kind] = ContactControlConfig(**{f: (tuple(v) if isinstance(v, list) else float(v)) for f, v in k.items()})
    scalars = {f: v for f, v in c.items() if f not in ("plane", "point")}
    scalars["init_iterations"] = int(scalars.get("init_iterations", 3))
    if scalars.get("initial_command", "posture") not in ("posture", "flexible"):
        raise RobotConfigError(f"controller.initial_command: {scalars['initial_command']!r} is not 'posture' or "
                               "'flexible'")
    try:
        return ControllerConfig(**scalars, **kinds)
    except TypeError as err:
        raise RobotConfigError(f"controller: {err}") from None


def parse_config(cfg: dict) -> RobotConfig:
    """Type a parsed config dictionary (``tomllib.load`` output)."""
    m = _req(cfg, "model", "")
    extra = tuple(ExtraFrame(_req(x, "name", "model.extra_frames"), _req(x, "parent_frame", "model.extra_frames"),
                             _numbers(x, "translation", "model.extra_frames", 3, (0.0, 0.0, 0.0)))
                  for x in m.get("extra_frames", []))
    model = ModelConfig(str(_req(m, "distribution", "model")), str(_req(m, "urdf", "model")),
                        str(m["srdf"]) if "srdf" in m else None, extra)
    j = _req(cfg, "joints", "")
    joints = JointTables(stiffness=dict(_req(j, "stiffness", "joints")),
                         position_margin=dict(_req(j, "position_margin", "joints")),
                         torque_weight=dict(_req(j, "torque_weight", "joints")), damping=dict(j.get("damping", {})),
                         effort=dict(j.get("effort", {})), default_position=dict(j.get("default_position", {})))
    lim, posture, timing, c = (_req(cfg, k, "") for k in ("limits", "posture", "timing", "commands"))
    effectors: dict[str, EffectorConfig] = {}
    for e in _req(cfg, "effectors", ""):
        eff = _effector(e)
        if eff.name in effectors:
            raise RobotConfigError(f"effectors[{eff.name}]: given twice")
        effectors[eff.name] = eff
    commands = CommandConfig(
        clamp_radius=_numbers(c, "clamp_radius", "commands", 2), cutoff_hz=_number(c, "cutoff_hz", "commands"),
        max_velocity=_numbers(c, "max_velocity", "commands", 2),
        max_acceleration=_numbers(c, "max_acceleration", "commands", 2),
        push_force_rate=_number(c, "push_force_rate", "commands"),
        push_force_clamp=_number(c, "push_force_clamp", "commands"),
        velocity_timeout=_number(c, "velocity_timeout", "commands"),
    )
    return RobotConfig(
        name=str(cfg.get("name", "robot")), model=model, joints=joints,
        velocity_ratio=_number(lim, "velocity_ratio", "limits"), torque_ratio=_number(lim, "torque_ratio", "limits"),
        controller_torque_ratio=_number(lim, "controller_torque_ratio", "limits", 0.75),
        posture_weight=_number(posture, "weight", "posture"),
        posture_velocity_weight=_number(posture, "velocity_weight", "posture"),
        posture_clamp=_number(posture, "clamp", "posture"), base_weight=_number(posture, "base_weight", "posture"),
        effectors=effectors, commands=commands, control=_controller(_req(cfg, "controller", "")),
        dt=_number(timing, "dt", "timing"), startup_ramp=_number(timing, "startup_ramp", "timing"),
        sim=dict(cfg.get("sim", {})), plant=dict(cfg.get("plant", {})),
    )
