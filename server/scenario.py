"""Scenario files: a YAML description of one teleoperation run, validated with pydantic v2.

The format is the users' contract (``docs/scenarios.md``). Every model forbids unknown keys and
non-finite numbers; :func:`load_scenario` then checks what needs the robot and the event order
(effector names, contact states over time, force and speed bounds, joint names and limits). Every
failure is a :class:`ScenarioError` whose lines name the field, e.g. ``events[3].push.normal_force: ...``.

Units and frames (``docs/conventions.md``): seconds, metres, m/s, newtons; positions and normals in
the world frame; contact forces in the contact frame; quaternions ``[x, y, z, w]``.
"""

from __future__ import annotations

import difflib
import tomllib
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    StrictBool,
    ValidationError,
    field_validator,
    model_validator,
)

import scenarios as _shipped
from controller.robot import ROBOTS_DIR, RobotConfigError, load_robot
from sim.spec import Disturbance, ModelError, WorldObject

SCENARIOS_DIR = Path(_shipped.__file__).resolve().parent
CONTROLLERS = ("kinematic", "open_loop", "admittance", "seiko")
ACTIONS = ("move", "velocity", "contact", "push", "override_force", "disturbance", "controller")

Real = Annotated[float, Field(strict=True, allow_inf_nan=False)]          # a finite number
Positive = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0)]
NonNegative = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0)]
Vec3 = tuple[Real, Real, Real]
Quat = tuple[Real, Real, Real, Real]


def _nonzero_normal(v):
    if np.linalg.norm(v) < 1e-6:
        raise ValueError("a normal of zero length")
    return v


Normal = Annotated[Vec3, AfterValidator(_nonzero_normal)]   # a direction: any length but zero


class ScenarioError(ValueError):
    """A scenario was refused. ``errors`` lists ``(field, message)``; ``str()`` gives one line each."""

    def __init__(self, errors: list[tuple[str, str]], source: str | None = None):
        self.errors = errors
        self.source = source
        super().__init__("\n".join(f"{f}: {m}" if f else m for f, m in errors))


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


# --- events -------------------------------------------------------------------------------------
class Move(_Model):
    """Move a free effector's goal: absolute world ``position`` (m) or ``delta`` (m) from its current
    goal, optional ``orientation`` (quaternion xyzw, world), at ``speed`` m/s (``angular_speed`` rad/s)."""

    effector: str
    position: Vec3 | None = None
    delta: Vec3 | None = None
    orientation: Quat | None = None
    speed: Positive = 0.05
    angular_speed: Positive = 0.3

    @model_validator(mode="after")
    def _one_target(self):
        if self.position is not None and self.delta is not None:
            raise ValueError("give position or delta, not both")
        if self.position is None and self.delta is None and self.orientation is None:
            raise ValueError("give one of position, delta or orientation")
        if self.orientation is not None and np.linalg.norm(self.orientation) < 1e-6:
            raise ValueError("orientation: a quaternion of zero norm")
        return self


class Velocity(_Model):
    """Stream a world twist for ``duration`` s: ``linear`` m/s, ``angular`` rad/s (free effector)."""

    effector: str
    linear: Vec3
    angular: Vec3 = (0.0, 0.0, 0.0)
    duration: Positive


class Contact(_Model):
    """Enable or disable a contact. ``normal`` (world, toward the robot): point contacts only."""

    effector: str
    enabled: StrictBool
    normal: Vec3 | None = None

    @field_validator("normal")
    @classmethod
    def _nonzero(cls, v):
        if v is not None and np.linalg.norm(v) < 1e-6:
            raise ValueError("a normal of zero length")
        return v


class Push(_Model):
    """Pushing mode on an enabled contact: drive its normal force to ``normal_force`` N (null: stop)."""

    effector: str
    normal_force: NonNegative | None


class ControllerSwitch(_Model):
    mode: Literal[CONTROLLERS]


class ControllerGains(_Model):
    """Overrides of the robot config's ``[controller]`` gains for this scenario (paper eq. 10)."""

    gain_p: NonNegative | None = None   # 1/s
    gain_d: NonNegative | None = None   # –
    torque_limits: StrictBool = True    # eq. (11i)/(12) on; off reproduces Fig. 7's middle column


class Event(_Model):
    """One timed command: ``at`` seconds from the start and exactly one action key."""

    at: NonNegative
    move: Move | None = None
    velocity: Velocity | None = None
    contact: Contact | None = None
    push: Push | None = None
    override_force: dict[str, Vec3] | None = None   # N, contact frame; {} clears every override
    disturbance: Disturbance | None = None
    controller: ControllerSwitch | None = None

    @model_validator(mode="after")
    def _one_action(self):
        given = [a for a in ACTIONS if getattr(self, a) is not None]
        if len(given) != 1:
            raise ValueError(f"needs exactly one action key among {', '.join(ACTIONS)}; got "
                             f"{', '.join(given) if given else 'none'}")
        return self

    @property
    def kind(self) -> str:
        """The action key of this event (``"move"``, ``"push"``…)."""
        return next(a for a in ACTIONS if getattr(self, a) is not None)

    @property
    def action(self):
        return getattr(self, self.kind)


class Initial(_Model):
    """Contacts enabled at reset; ``normals`` (world, toward the robot) for point contacts among them;
    ``joints``: absolute angles (rad) replacing the default posture's, within the robot's limits."""

    contacts: list[str] = ["left_foot", "right_foot"]
    normals: dict[str, Normal] = {}
    joints: dict[str, Real] = {}


class Scenario(_Model):
    """A whole scenario file. ``duration`` in simulated seconds."""

    name: str
    description: str = ""
    robot: str = "talos"
    duration: Positive
    controller: Literal[CONTROLLERS] = "kinematic"
    world: list[WorldObject] = []
    model_error: ModelError | None = None
    controller_gains: ControllerGains = ControllerGains()
    initial: Initial = Initial()
    events: list[Event] = []
    _source: str | None = PrivateAttr(None)

    @field_validator("description")
    @classmethod
    def _strip(cls, v: str) -> str:
        return v.strip()

    @property
    def source(self) -> str | None:
        """The file this scenario was loaded from, if any."""
        return self._source

    def with_controller(self, mode: str) -> Scenario:
        """This scenario run with ``mode``: a scenario that switches controller mid-run (``controller``
        events, e.g. open loop first as in Fig. S1) keeps its start and switches to ``mode``
        instead; one without such events runs ``mode`` throughout. ``kinematic`` (no physics) cannot
        follow a physics start nor be followed by a controller: it, or a start in ``kinematic``,
        makes the whole run ``mode`` (its switches switch to ``mode``, a no-op)."""
        switches = [e for e in self.events if e.kind == "controller"]
        events = [e.model_copy(update={"controller": e.action.model_copy(update={"mode": mode})})
                  if e.kind == "controller" else e for e in self.events]
        if not switches or "kinematic" in (mode, self.controller):
            return self.model_copy(update={"controller": mode, "events": events})
        return self.model_copy(update={"events": events})

    def timeline(self) -> list[tuple[int, Event]]:
        """``(index, event)`` in application order: by ``at``, file order for equal times."""
        return sorted(enumerate(self.events), key=lambda ie: ie[1].at)

    def to_yaml(self) -> str:
        """The resolved scenario (defaults filled in) as YAML; it loads back to an equal scenario."""
        data = self.model_dump(mode="json")
        data["events"] = [{"at": e["at"], k: _drop_none(e[k], keep=("normal_force",))}
                          for e, k in ((e, ev.kind) for e, ev in zip(data["events"], self.events))]
        return yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=110)


def _drop_none(value, keep=()):
    if isinstance(value, dict):
        return {k: _drop_none(v, keep) for k, v in value.items() if v is not None or k in keep}
    return value


# --- robot facts the checks need (read from the robot config, no model loading) -----------------
@dataclass(frozen=True)
class EffectorInfo:
    kind: str                          # "plane" | "point"
    support: bool
    normal_force: tuple[float, float]  # N, [min once loaded, max]


@dataclass(frozen=True)
class RobotInfo:
    """What validation needs from a robot config: effectors, the command speed limits (``max_speed``
    m/s, ``max_angular_speed`` rad/s, the config's ``commands.max_velocity``) and the joints' limits
    (:attr:`joint_limits`, which loads the robot model on first use)."""

    name: str
    effectors: dict[str, EffectorInfo]
    max_speed: float
    max_angular_speed: float
    config: Path | None = field(default=None, compare=False, repr=False)      # the TOML the joints load from
    joints: dict[str, tuple[float, float]] | None = field(default=None, compare=False, repr=False)

    @classmethod
    def from_config(cls, name: str) -> RobotInfo:
        path = Path(name) if Path(name).suffix else ROBOTS_DIR / f"{name}.toml"
        if not path.exists():
            shipped = ", ".join(sorted(p.stem for p in ROBOTS_DIR.glob("*.toml")))
            raise ScenarioError([("robot", f"unknown robot {name!r} (shipped: {shipped})")])
        with open(path, "rb") as f:
            cfg = tomllib.load(f)
        effs = {e["name"]: EffectorInfo(e["kind"], bool(e.get("support", e["kind"] == "plane")),
                                        tuple(float(x) for x in e["normal_force"])) for e in cfg["effectors"]}
        vmax = cfg["commands"]["max_velocity"]
        return cls(str(cfg.get("name", name)), effs, float(vmax[0]), float(vmax[1]), config=path)

    @classmethod
    def from_robot(cls, robot) -> RobotInfo:
        """From a loaded :class:`controller.robot.Robot`."""
        effs = {n: EffectorInfo(e.kind, e.support, (e.normal_force_min, e.normal_force_max))
                for n, e in robot.effectors.items()}
        return cls(robot.name, effs, float(robot.commands.max_velocity[0]), float(robot.commands.max_velocity[1]),
                   joints=_joint_limits(robot))

    @cached_property
    def joint_limits(self) -> dict[str, tuple[float, float]]:
        """rad, ``joint name: (lower, upper)``: the robot's ``position_lower``/``position_upper`` (URDF
        limits less the config's margins). Raises :class:`ScenarioError` on ``robot`` if the model
        cannot be loaded."""
        if self.joints is not None:
            return self.joints
        if self.config is None:
            raise ScenarioError([("robot", f"no joint limits known for robot {self.name!r}")])
        path = self.config.resolve()
        try:
            return dict(_config_joint_limits(str(path), path.stat().st_mtime_ns))   # a copy of the cached one
        except (RobotConfigError, OSError, KeyError) as exc:
            raise ScenarioError([("robot", f"cannot load the robot model of {str(self.config)!r}: {exc}")]) from None


def _joint_limits(robot) -> dict[str, tuple[float, float]]:
    return {n: (float(lo), float(hi)) for n, lo, hi in zip(robot.joint_names, robot.position_lower,
                                                            robot.position_upper, strict=True)}


@lru_cache(maxsize=8)
def _config_joint_limits(path: str, mtime_ns: int) -> dict[str, tuple[float, float]]:
    return _joint_limits(load_robot(path))


# --- validation ---------------------------------------------------------------------------------
_TAGS = {"wall", "box"}


def _loc(loc: tuple) -> str:
    parts: list[str] = []
    for i, p in enumerate(loc):
        if isinstance(p, int):
            parts.append(f"[{p}]")
        elif p in _TAGS and i >= 2 and loc[0] == "world" and isinstance(loc[i - 1], int):
            continue                      # discriminated-union tag, not a key of the file
        else:
            parts.append(f".{p}" if parts else str(p))
    return "".join(parts)


def _message(err: dict) -> str:
    kind = err["type"]
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "missing":
        return "too few values" if err["loc"] and isinstance(err["loc"][-1], int) else "required key missing"
    if kind == "union_tag_not_found":
        return f"missing key 'type' (one of: {', '.join(sorted(_TAGS))})"
    msg = err["msg"].removeprefix("Value error, ")
    if kind == "finite_number" or msg == "must be finite":
        return f"must be a finite number (NaN or inf given): {err.get('input')!r}"
    if "input" in err and not isinstance(err["input"], dict | list):
        msg += f", got {err['input']!r}"
    return msg


def check_scenario(scn: Scenario, info: RobotInfo) -> list[tuple[str, str]]:
    """Checks that need the robot and the timeline; returns ``(field, message)`` pairs (empty: valid)."""
    errors: list[tuple[str, str]] = []
    effs = info.effectors
    known = ", ".join(effs)

    def effector(name: str, field: str) -> bool:
        if name not in effs:
            errors.append((field, f"unknown effector {name!r}; known: {known}"))
            return False
        return True

    init = scn.initial
    for j, name in enumerate(init.contacts):
        effector(name, f"initial.contacts[{j}]")
    if len(set(init.contacts)) != len(init.contacts):
        errors.append(("initial.contacts", "an effector is listed twice"))
    if not any(effs[n].support for n in init.contacts if n in effs):
        supports = ", ".join(n for n, e in effs.items() if e.support)
        errors.append(("initial.contacts", f"no support contact enabled (one of {supports}): the robot cannot stand"))
    for name in init.normals:
        if effector(name, f"initial.normals.{name}"):
            if effs[name].kind != "point":
                errors.append((f"initial.normals.{name}", f"{name} is a plane contact: its normal is its frame z"))
            elif name not in init.contacts:
                errors.append((f"initial.normals.{name}", f"{name} is not in initial.contacts"))
    if init.joints:
        try:
            limits = info.joint_limits
        except ScenarioError as exc:
            errors += exc.errors
            limits = None
        for name, angle in init.joints.items() if limits is not None else ():
            if name not in limits:
                close = difflib.get_close_matches(name, limits, n=1, cutoff=0.75)
                hint = (f"; did you mean {close[0]!r}?" if close
                        else f" ({len(limits)} joints, e.g. {next(iter(limits))!r})")
                errors.append((f"initial.joints.{name}", f"unknown joint {name!r}{hint}"))
            elif not limits[name][0] <= angle <= limits[name][1]:
                lo, hi = limits[name]
                errors.append((f"initial.joints.{name}", f"{angle} rad is outside {name}'s limits "
                                                         f"[{lo:.3f}, {hi:.3f}] rad"))
    if scn.model_error is not None and scn.model_error.payload is not None:
        effector(scn.model_error.payload.effector, "model_error.payload.effector")

    enabled = set(init.contacts)     # requested contact states, simulated in time order
    for i, ev in scn.timeline():
        where = f"events[{i}]"
        if ev.at > scn.duration + 1e-12:
            errors.append((f"{where}.at", f"{ev.at} s is after the end of the scenario (duration {scn.duration} s)"))
        a, kind = ev.action, ev.kind
        if kind in ("move", "velocity") and effector(a.effector, f"{where}.{kind}.effector"):
            if a.effector in enabled:
                errors.append((f"{where}.{kind}.effector",
                               f"{a.effector} is in contact at t = {ev.at} s; disable it before moving it"))
            speed, turn = ((a.speed, a.angular_speed) if kind == "move"
                           else (float(np.linalg.norm(a.linear)), float(np.linalg.norm(a.angular))))
            if speed > info.max_speed + 1e-12:
                key = "speed" if kind == "move" else "linear"
                errors.append((f"{where}.{kind}.{key}", f"{speed} m/s is above the limit {info.max_speed} m/s"))
            if turn > info.max_angular_speed + 1e-12:
                key = "angular_speed" if kind == "move" else "angular"
                errors.append((f"{where}.{kind}.{key}",
                               f"{turn} rad/s is above the limit {info.max_angular_speed} rad/s"))
        elif kind == "contact" and effector(a.effector, f"{where}.contact.effector"):
            if a.normal is not None and effs[a.effector].kind != "point":
                errors.append((f"{where}.contact.normal",
                               f"{a.effector} is a plane contact: its normal is its frame z"))
            (enabled.add if a.enabled else enabled.discard)(a.effector)
        elif kind == "push" and effector(a.effector, f"{where}.push.effector") and a.normal_force is not None:
            if a.effector not in enabled:
                errors.append((f"{where}.push.effector",
                               f"{a.effector} is not an enabled contact at t = {ev.at} s (enable it first)"))
            lo, hi = effs[a.effector].normal_force
            if not lo <= a.normal_force <= hi:
                errors.append((f"{where}.push.normal_force",
                               f"{a.normal_force} N is outside {a.effector}'s bounds [{lo}, {hi}] N"))
        elif kind == "override_force":
            for name in a:
                if effector(name, f"{where}.override_force.{name}") and name not in enabled:
                    errors.append((f"{where}.override_force.{name}", f"{name} is not in contact at t = {ev.at} s"))
    return errors


def parse_scenario(data, info: RobotInfo | None = None, source: str | None = None) -> Scenario:
    """Validate a parsed YAML document; raises :class:`ScenarioError` naming each bad field."""
    if not isinstance(data, dict):
        raise ScenarioError([("", f"a scenario is a mapping of keys, got {type(data).__name__}")], source)
    try:
        scn = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError([(_loc(e["loc"]), _message(e)) for e in exc.errors()], source) from None
    try:
        info = info if info is not None else RobotInfo.from_config(scn.robot)
    except ScenarioError as exc:
        exc.source = source
        raise
    errors = check_scenario(scn, info)
    if errors:
        raise ScenarioError(errors, source)
    scn._source = source
    return scn


class _UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a key given twice in one mapping (a likely typo)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"key {key!r} given twice",
                                                        key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep)


def parse_yaml(text: str, info: RobotInfo | None = None, source: str | None = None) -> Scenario:
    """Parse and validate scenario YAML text."""
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "yaml"
        problem = getattr(exc, "problem", None) or str(exc)
        raise ScenarioError([(where, f"invalid YAML: {problem}")], source) from None
    return parse_scenario(data, info, source)


def resolve(name_or_path: str | Path) -> Path:
    """A scenario file path from a path or the name of a shipped scenario (``left_hand_reach``)."""
    p = Path(name_or_path)
    if p.exists():
        return p
    shipped = SCENARIOS_DIR / f"{name_or_path}.yaml"
    if p.suffix == "" and shipped.exists():
        return shipped
    names = ", ".join(s.name for s in list_scenarios())
    raise ScenarioError([("", f"no scenario file or shipped scenario {str(name_or_path)!r} (shipped: {names})")])


def load_scenario(name_or_path: str | Path, info: RobotInfo | None = None) -> Scenario:
    """Load and validate a scenario by shipped name or file path."""
    path = resolve(name_or_path)
    return parse_yaml(path.read_text(encoding="utf-8"), info, source=str(path))


@dataclass(frozen=True)
class ScenarioInfo:
    name: str
    description: str
    path: Path


def list_scenarios() -> list[ScenarioInfo]:
    """The shipped scenarios (``scenarios/*.yaml``), sorted by name, with their descriptions."""
    out = []
    for path in sorted(SCENARIOS_DIR.glob("*.yaml")):
        try:
            data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
            desc = str(data.get("description", "")).strip()
        except (yaml.YAMLError, AttributeError) as exc:
            desc = f"(unreadable: {exc})"
        out.append(ScenarioInfo(path.stem, " ".join(desc.split()), path))
    return out
