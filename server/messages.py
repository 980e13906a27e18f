"""The JSON messages of the bus protocol as pydantic models (``docs/protocol.md``).

Producers build these objects and send :meth:`Message.to_json`; consumers
parse what they receive with ``Model.model_validate(obj)``. Every model forbids unknown keys, so a
key a producer adds without documenting it fails the protocol test (``tests/test_messages.py``,
which also checks the keys shown in ``docs/protocol.md`` against these models, both ways).
The control state keeps its dict fast path in the 50 Hz publisher (:func:`server.nodes.state.message`);
its model is the schema the consumers parse and the test checks a real message against.

Units are SI (m, rad, N, N·m, s; timings in ms where the key says ``_ms``); quaternions ``xyzw``;
non-finite numbers are sent as null.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict

Vector = list[float | None]          # a non-finite number travels as null


def vector(v: Vector | None) -> np.ndarray:
    """A message vector as a float array, null entries (non-finite numbers) as NaN."""
    return np.array([np.nan if x is None else x for x in (v or ())], float)


class Message(BaseModel):
    model_config = ConfigDict(extra="forbid")

    def to_json(self) -> dict:
        """The dict of this message (only the keys that were given), for :func:`server.protocol.dumps`."""
        return self.model_dump(exclude_unset=True)


# --- replies of every queryable -----------------------------------------------------------------
class ReplyError(Message):
    field: str                                   # dotted path into the request (``push.normal_force``)
    message: str
    kind: Literal["invalid", "refused", "unavailable", "not_found"]


class Reply(Message):
    """``{"ok": true, "protocol", "type", "result"}`` or ``{"ok": false, "protocol", "type", "error"}``."""

    ok: bool
    protocol: int
    type: str | None
    result: dict[str, Any] | None = None
    error: ReplyError | None = None


# --- P/control/events ---------------------------------------------------------------------------
class ControlEvent(Message):
    protocol: int
    time: float | None                           # s, robot time of the last sensor frame (null before)
    level: Literal["INFO", "WARN", "ERROR"]
    text: str


# --- P/control/session -------------------------------------------------------------------------
class SessionMessage(Message):
    """One message of a control session's stream: ``start`` (seq 0) or ``command`` (seq 1, 2, …)."""

    protocol: int
    kind: Literal["start", "command"]
    epoch: int                                   # the robot epoch
    session: int                                 # the control session: new at each (re)initialisation
    seq: int                                     # 0 (start), then +1 per accepted operator command
    at: float                                    # s, pipeline time of the tick that first saw it (start: 0)
    robot_time: float | None = None              # start: s, robot time of the session's first frame
    controller: str | None = None                # start: the controller mode at the start
    scenario: str | None = None                  # start: the control node's scenario, YAML text
    event: dict[str, Any] | None = None          # command: the scenario event without ``at``


# --- P/recorder/status --------------------------------------------------------------------------
class RecorderStatus(Message):
    """Not recording: ``protocol``, ``recording`` false, ``bad_messages``; recording: also the name,
    path, samples written and the start (Unix time, s). ``finishing``: the paths of stopped recordings
    whose footer is being added (server.nodes.recorder)."""

    protocol: int
    recording: bool
    bad_messages: int
    name: str | None = None
    path: str | None = None
    samples: int | None = None
    started: float | None = None
    finishing: list[str] = []                    # stopped recordings still being given Rerun's footer (paths)


# --- P/robot/info, P/robot/world and P/control/info -----------------------------------------------
class EffectorInfo(Message):
    """One effector of the robot: the one description every layer uses (the robot node's
    ``P/robot/info``, the scenario and command rules of :mod:`server.scenario_checks`, the UI)."""

    name: str
    kind: Literal["plane", "point"]
    size: int                                    # wrench values: 6 (plane) or 3 (point)
    support: bool
    normal_force: tuple[float, float]            # N, [min once loaded, max]

    @classmethod
    def of(cls, effector) -> EffectorInfo:
        """From a robot config's effector (``controller.robot_config.EffectorConfig``)."""
        return cls(name=effector.name, kind=effector.kind, size=effector.size,
                   support=effector.support, normal_force=(effector.normal_force_min, effector.normal_force_max))


class FramePlacement(Message):
    """A frame fixed on a joint of the model built from ``RobotModelDescription.urdf``."""

    joint: str                                   # the parent joint's name (Pinocchio)
    position: tuple[float, float, float]         # m, in the joint frame
    quaternion: tuple[float, float, float, float]  # xyzw, in the joint frame


class RobotModelDescription(Message):
    """What a front end needs to draw and pose the robot without the project's model code: the URDF
    text (Pinocchio builds the same joint order from it with a free-flyer base), its mesh URIs as
    written (their bytes are served by ``P/robot/mesh``), the effector frames (some are extra frames
    of the robot config, not in the URDF) and the default posture."""

    urdf: str                                    # URDF XML
    base: Literal["free_flyer"]
    meshes: list[str]                            # mesh URIs of the URDF's <visual> elements
    frames: dict[str, FramePlacement]            # effector name → its contact frame
    q_default: list[float]                       # nq, Pinocchio layout, soles on z = 0


class FrameHeader(Message):
    format: str
    bytes: int
    fields: list[str]


class FrameField(Message):
    name: str
    offset: int                                  # bytes from the frame start
    size: int                                    # float64 values


class SensorLayoutDescription(Message):
    header: FrameHeader
    sensor_bytes: int
    command_bytes: int
    fields: list[FrameField]


class RobotDescription(Message):
    protocol: int
    robot: str
    joint_names: list[str]
    effectors: list[EffectorInfo]
    sensor_layout: SensorLayoutDescription
    control_dt: float                            # s
    epoch: int
    scenario: str | None
    model: RobotModelDescription


class WorldShape(Message):
    """A world object as the box the simulator builds for it (a wall is a box behind its face)."""

    type: Literal["wall", "box"]
    size: tuple[float, float, float]             # m, full edge lengths along the box's own axes
    position: tuple[float, float, float]         # m, world, centre
    quaternion: tuple[float, float, float, float]  # xyzw, world


class WorldMessage(Message):
    protocol: int
    world: list[dict[str, Any]]                  # docs/scenarios.md ``world:`` entries
    shapes: list[WorldShape]                     # the same objects, in the same order, as boxes


class ControlInfo(Message):
    """``P/control/info``: what the control node accepts (the UI's menus and input bounds)."""

    protocol: int
    robot: str
    modes: list[str]                             # controller modes of the ``controller`` command
    scenarios: list[str]                         # scenario names the ``reset`` command accepts
    max_speed: float                             # m/s, the ``move`` command's bound
    max_angular_speed: float                     # rad/s


# --- P/control/state ----------------------------------------------------------------------------
class ContactMessage(Message):
    phase: Literal["disabled", "enabling", "enabled", "disabling"]
    enabled: bool
    force_desired: Vector                        # N, contact frame
    force_measured: Vector | None
    torque_desired: Vector | None = None         # N·m, plane contacts only
    torque_measured: Vector | None = None
    cop_desired: Vector | None = None            # m, sole frame; null under 1 N
    cop_measured: Vector | None = None
    push_force: float | None
    override_force: Vector | None
    rotation: list[Vector]                       # the frame the forces are in, in the world


class EffectorMessage(Message):
    target: Vector                               # m, world
    target_quaternion: Vector                    # xyzw
    desired: Vector
    desired_quaternion: Vector
    tracking_error: float                        # m
    saturated: bool


class SolverMessage(Message):
    retargeting: str | None
    controller: str | None
    faults: int
    controller_faults: int
    retargeting_faults: int
    last_error: str | None
    retargeting_ms: float | None
    tick_ms: float | None
    controller_ms: float | None
    tick_ms_p99: float | None
    loop_ms_p99: float | None
    tick_hz: float | None
    deadline_misses: int
    ticks: int
    tick_errors: int
    init_failures: int


class DesiredState(Message):
    """The retargeted (desired) state of the control state: what a recording logs
    (:meth:`server.recording.Recorder.log_state`), from the live message or the lockstep runner's tick."""

    contacts: dict[str, ContactMessage]
    effectors: dict[str, EffectorMessage]
    q_desired: Vector                            # nq, Pinocchio layout


class ControlState(DesiredState):
    protocol: int
    mode: str
    time: float | None                           # s, robot time of the last sensor frame
    control_time: float                          # s since the last (re)initialisation
    pipeline_time: float = 0.0                   # s, robot.dt × ticks run since it (≤ control_time: skipped frames)
    robot_link: Literal["ok", "lost"]
    robot_link_reason: str | None
    epoch: int | None
    session: int | None = None                   # the control session (P/control/session), null before one
    session_seq: int = 0                         # the last seq published on P/control/session in it
    scenario: str
    fell: bool
    robot_state: str | None
    recording: RecorderStatus | None
    joint_command: Vector                        # n, rad
    joints_measured: Vector | None
    imu_quaternion: Vector | None
    torque_ratio: Vector | None
    solver: SolverMessage


MESSAGES = {"P/control/state": ControlState, "P/control/events": ControlEvent, "P/recorder/status": RecorderStatus,
            "P/robot/info": RobotDescription, "P/robot/world": WorldMessage, "P/control/info": ControlInfo,
            "P/control/session": SessionMessage, "replies": Reply}
