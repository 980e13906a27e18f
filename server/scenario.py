"""Scenario files: a YAML description of one teleoperation run, validated with pydantic v2.

The format is the users' contract (``docs/scenarios.md``). Every model forbids unknown keys and
non-finite numbers; :func:`load_scenario` then checks what needs the robot and the event order
(effector names, contact states over time, force and speed bounds, joint names and limits:
:func:`server.scenario_checks.check_scenario`, re-exported here with :class:`RobotInfo`). Every
failure is a :class:`ScenarioError` whose lines name the field, e.g. ``events[3].push.normal_force: ...``.

Units and frames (``docs/conventions.md``): seconds, metres, m/s, newtons; positions and normals in
the world frame; contact forces in the contact frame; quaternions ``[x, y, z, w]``.
"""

from __future__ import annotations

from dataclasses import dataclass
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

import seiko_teleop.scenarios as _shipped
from seiko_teleop.controller.pipeline import MODES
from seiko_teleop.controller.robot_config import shipped
from seiko_teleop.controller.robots import DEFAULT_ROBOT
from seiko_teleop.server.scenario_checks import EffectorInfo, RobotInfo, ScenarioError, check_scenario
from seiko_teleop.sim.spec import Disturbance, ModelError, WorldObject

__all__ = ["ACTIONS", "CONTROLLERS", "Contact", "ControllerGains", "ControllerSwitch", "EffectorInfo", "Event",
           "Initial", "Move", "Push", "RobotInfo", "Scenario", "ScenarioError", "ScenarioInfo", "Velocity",
           "check_scenario", "list_scenarios", "load_scenario", "parse_scenario", "parse_yaml", "resolve"]

SCENARIOS_DIR = Path(_shipped.__file__).resolve().parent
CONTROLLERS = MODES             # controller.pipeline.MODES: the one list of controller modes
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
    robot: str = DEFAULT_ROBOT
    duration: Positive
    controller: Literal[CONTROLLERS] = "kinematic"
    world: list[WorldObject] = []
    model_error: ModelError | None = None
    controller_gains: ControllerGains = ControllerGains()
    initial: Initial = Initial()
    events: list[Event] = []
    stop_at_fall: StrictBool = False       # end the run at the first fall (a batch run needs no more)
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

    def to_data(self) -> dict:
        """The resolved scenario (defaults filled in) as the document of a scenario file (JSON types,
        events as ``{at, <kind>: action}``): :func:`parse_scenario` takes it back to an equal scenario."""
        data = self.model_dump(mode="json")
        data["events"] = [{"at": e["at"], k: _drop_none(e[k], keep=("normal_force",))}
                          for e, k in ((e, ev.kind) for e, ev in zip(data["events"], self.events))]
        return data

    def to_yaml(self) -> str:
        """The resolved scenario (defaults filled in) as YAML; it loads back to an equal scenario."""
        return yaml.dump(self.to_data(), Dumper=_SafeDumper, sort_keys=False, default_flow_style=None, width=110)


def _drop_none(value, keep=()):
    if isinstance(value, dict):
        return {k: _drop_none(v, keep) for k, v in value.items() if v is not None or k in keep}
    return value


# libyaml's parser and emitter (in PyYAML's wheels) where present: a live session's scenario of 9001
# commands (1 MB of YAML) took 18 s to load and 6 s to dump in PyYAML's pure-Python ones, the
# recorder's stop (docs/benchmarks.md, the recorder's stop). Same safe constructors and representers.
_SafeLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_SafeDumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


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


class _UniqueKeyLoader(_SafeLoader):
    """The safe loader that refuses a key given twice in one mapping (a likely typo)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"key {key!r} given twice",
                                                        key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep)


def parse_yaml(text: str, info: RobotInfo | None = None, source: str | None = None,
               robot: str | None = None) -> Scenario:
    """Parse and validate scenario YAML text; ``robot`` (a robot name or config path) replaces the
    file's ``robot:`` key before validation."""
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "yaml"
        problem = getattr(exc, "problem", None) or str(exc)
        raise ScenarioError([(where, f"invalid YAML: {problem}")], source) from None
    if robot is not None and isinstance(data, dict):
        data = {**data, "robot": str(robot)}
    return parse_scenario(data, info, source)


def resolve_shipped(name_or_path: str | Path, directory: Path, kind: str) -> Path:
    """A file path from a path, or from the name of a shipped ``kind`` file (``directory/NAME.yaml``);
    :class:`ScenarioError` listing the shipped names otherwise."""
    p = Path(name_or_path)
    if p.exists():
        return p
    shipped = directory / f"{name_or_path}.yaml"
    if p.suffix == "" and shipped.exists():
        return shipped
    names = ", ".join(sorted(f.stem for f in directory.glob("*.yaml")))
    raise ScenarioError([("", f"no {kind} file or shipped {kind} {str(name_or_path)!r} (shipped: {names})")])


def resolve(name_or_path: str | Path) -> Path:
    """A scenario file path from a path or the name of a shipped scenario (``left_hand_reach``)."""
    return resolve_shipped(name_or_path, SCENARIOS_DIR, "scenario")


def load_scenario(name_or_path: str | Path, info: RobotInfo | None = None, robot: str | None = None) -> Scenario:
    """Load and validate a scenario by shipped name (``foot_lift``, ``<robot>/foot_lift``) or file path;
    ``robot`` overrides the file's ``robot:`` (``seiko scenario run --robot``)."""
    path = resolve(name_or_path)
    return parse_yaml(path.read_text(encoding="utf-8"), info, source=str(path), robot=robot)


@dataclass(frozen=True)
class ScenarioInfo:
    name: str
    description: str
    path: Path


def list_scenarios() -> list[ScenarioInfo]:
    """The shipped scenarios (``scenarios/*.yaml``, and per robot ``scenarios/<robot>/*.yaml`` named
    ``<robot>/<name>``), sorted by name, with their descriptions."""
    out = []
    per_robot = [p for robot in shipped() for p in sorted((SCENARIOS_DIR / robot).glob("*.yaml"))]
    for path in sorted(SCENARIOS_DIR.glob("*.yaml")) + per_robot:
        try:
            data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
            desc = str(data.get("description", "")).strip()
        except (yaml.YAMLError, AttributeError) as exc:
            desc = f"(unreadable: {exc})"
        name = path.relative_to(SCENARIOS_DIR).with_suffix("").as_posix()
        out.append(ScenarioInfo(name, " ".join(desc.split()), path))
    return out
