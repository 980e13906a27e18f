"""Teleop commands (``P/control/command``): the scenario event models with a ``type``, the same rules.

A command is one JSON object ``{"type": ..., <the fields of the scenario event>}``. It goes through

1. the pydantic model of that event (:mod:`server.scenario`: ``Move``, ``Velocity``, ``Contact``,
   ``Push``, ``ControllerSwitch``, ``sim.spec.Disturbance``), extra keys forbidden, finite numbers;
2. :func:`check_rules` — :func:`server.scenario_checks.check_action`, the robot rules of a scenario
   event (effector names, speed limits, push bounds, no move of a contact, no push on a free
   effector), against the contacts in contact now; then :class:`server.session.ControlSession`
   applies it directly to the Retargeter (whose operator API keeps its own argument checks, as a
   library must).

A failure is a :class:`CommandRejected` naming the field (``push.normal_force``) and its ``kind``:
``invalid`` (the command breaks a rule whatever the state: HTTP 422), ``refused`` (it conflicts
with the current state, e.g. a push on a free effector: 409), ``unavailable`` (a node needed for it
is not reachable: 503).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, field_validator

from seiko_teleop.controller.errors import CommandError
from seiko_teleop.controller.pipeline import ROBOT_MODES
from seiko_teleop.server.protocol import protocol_ok
from seiko_teleop.server.scenario import (
    Contact,
    ControllerSwitch,
    Event,
    Move,
    Positive,
    Push,
    RobotInfo,
    Vec3,
    Velocity,
)
from seiko_teleop.server.scenario_checks import check_action
from seiko_teleop.sim.spec import Disturbance

VELOCITY_DURATION = 0.2        # s, default life of a streamed twist (the Retargeter's velocity timeout)
VELOCITY_MAX_DURATION = 1.0    # s, longest life of one live twist: a stream that stops stops within 1 s
RECORDING_NAME = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
LIVE_MODES = ROBOT_MODES        # controller.pipeline.ROBOT_MODES: seiko, admittance, open_loop


class CommandRejected(CommandError):
    """A refused live command: the stack's :class:`~controller.errors.CommandError` (``field``, a
    dotted path, and ``message``) with the ``kind`` of the refusal (see the module docstring)."""

    def __init__(self, field: str, message: str, kind: str = "invalid"):
        super().__init__(field, message)
        self.kind = kind


class _Base(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class MoveCommand(Move):
    type: Literal["move"]


class VelocityCommand(Velocity):
    """A streamed twist; ``duration`` defaults to 0.2 s and is at most 1 s (a scenario event may
    stream longer): send it again to keep moving, so that an operator stream that stops just stops."""

    type: Literal["velocity"]
    duration: Positive = VELOCITY_DURATION

    @field_validator("duration")
    @classmethod
    def _live_duration(cls, v: float) -> float:
        if v > VELOCITY_MAX_DURATION:
            raise ValueError(f"at most {VELOCITY_MAX_DURATION} s for a live command (send it again to keep moving)")
        return v


class ContactCommand(Contact):
    type: Literal["contact"]


class PushCommand(Push):
    type: Literal["push"]


class OverrideForceCommand(_Base):
    """``forces``: effector → desired force (N, contact frame); ``{}`` clears every override."""

    type: Literal["override_force"]
    forces: dict[str, Vec3]


class ControllerCommand(ControllerSwitch):
    type: Literal["controller"]


class DisturbanceCommand(Disturbance):
    """``sim.spec.Disturbance`` (strict finite numbers: no NaN, ``true`` or ``"1"`` for a number)."""

    type: Literal["disturbance"]


class ResetCommand(_Base):
    """Restart the robot and the control stack, with a shipped scenario (its world, initial contacts
    and events) or the current one."""

    type: Literal["reset"]
    scenario: str | None = None


class RecordingCommand(_Base):
    type: Literal["recording"]
    action: Literal["start", "stop"]
    name: Annotated[str, Field(pattern=RECORDING_NAME)] | None = None


TeleopCommand = Annotated[MoveCommand | VelocityCommand | ContactCommand | PushCommand | OverrideForceCommand
                          | ControllerCommand | DisturbanceCommand | ResetCommand | RecordingCommand,
                          Field(discriminator="type")]
COMMAND_TYPES = ("move", "velocity", "contact", "push", "override_force", "controller", "disturbance", "reset",
                 "recording")
RETARGETER_TYPES = ("move", "velocity", "contact", "push", "override_force", "controller")
_ADAPTER = TypeAdapter(TeleopCommand)


def field_path(loc) -> str:
    """``("push", "normal_force")`` → ``push.normal_force``; list indices as ``[i]``."""
    out = ""
    for p in loc:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def error_message(err: dict) -> str:
    kind = err["type"]
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "missing":
        return "required key missing"
    if kind == "union_tag_not_found":
        return f"missing key 'type' (one of: {', '.join(COMMAND_TYPES)})"
    if kind == "union_tag_invalid":
        tag = (err.get("ctx") or {}).get("tag")
        return f"unknown command type {tag!r}; one of: {', '.join(COMMAND_TYPES)}"
    msg = err["msg"].removeprefix("Value error, ")
    if kind == "finite_number":
        return f"must be a finite number (NaN or inf given): {err.get('input')!r}"
    if "input" in err and not isinstance(err["input"], dict | list):
        msg += f", got {err['input']!r}"
    return msg


def first_error(exc: ValidationError, prefix: tuple = ()) -> CommandRejected:
    e = exc.errors()[0]
    loc = tuple(e["loc"])
    if e["type"] in ("union_tag_not_found", "union_tag_invalid"):
        loc = ("type",)
    return CommandRejected(field_path(prefix + loc), error_message(e))


def parse_command(obj) -> BaseModel:
    """Validate a decoded JSON command (a dict; ``protocol`` may be given and must be 1)."""
    if not isinstance(obj, dict):
        raise CommandRejected("", f"a command is a JSON object with a 'type', got {type(obj).__name__}")
    obj = dict(obj)
    version = obj.pop("protocol", 1)
    if not protocol_ok(version):
        raise CommandRejected("protocol", f"this node speaks protocol 1 (an integer), got {version!r}")
    try:
        return _ADAPTER.validate_python(obj)
    except ValidationError as exc:
        raise first_error(exc) from None


def as_event(cmd: BaseModel) -> Event:
    """The scenario event (``at = 0``) of a retargeter command, for the dispatcher and the checks."""
    if cmd.type == "override_force":
        return Event(at=0.0, override_force=dict(cmd.forces))
    return Event(at=0.0, **{cmd.type: cmd})


def check_rules(cmd: BaseModel, info: RobotInfo, enabled: set[str]) -> None:
    """The robot rules for a command given the effectors in contact now (``enabled``), checked once
    (:func:`server.scenario_checks.check_action`, the rules of a scenario event).

    Raises :class:`CommandRejected`: ``invalid`` for what no state would allow (an unknown effector,
    a speed above the limit, a force outside the bounds), ``refused`` for a conflict with the state;
    an ``invalid`` error is reported before a ``refused`` one.
    """
    if cmd.type == "controller" and cmd.mode not in LIVE_MODES:
        raise CommandRejected("controller.mode", f"{cmd.mode!r} is the robot-less mode of the scenario runner; "
                                                 f"the live service runs one of {', '.join(LIVE_MODES)}")
    if cmd.type not in RETARGETER_TYPES + ("disturbance",) or cmd.type == "controller":
        return
    errors = check_action(cmd.type, command_action(cmd), info, enabled)
    errors.sort(key=lambda e: e[2])                  # invalid (False) first
    if errors:
        field, message, refused = errors[0]
        raise CommandRejected(field, message, "refused" if refused else "invalid")


def command_action(cmd: BaseModel):
    """The action a retargeter or disturbance command carries: the command itself (a ``Move`` …), or the
    ``forces`` mapping of an ``override_force``."""
    return dict(cmd.forces) if cmd.type == "override_force" else cmd


def describe(cmd: BaseModel) -> str:
    """One line for the events stream."""
    fields = cmd.model_dump(exclude_none=True, exclude={"type"})
    return f"{cmd.type} " + " ".join(f"{k}={v}" for k, v in fields.items())


class QueuedDisturbances:
    """The live node's plant for a scenario ``disturbance``: queued for the robot node (the node's
    forwarder thread sends it, so that the loop never waits for the robot's reply)."""

    def __init__(self, outbox):
        self.outbox = outbox

    def disturb(self, d, t: float) -> None:
        self.outbox.put({"type": "disturbance", **d.model_dump(mode="json")})
