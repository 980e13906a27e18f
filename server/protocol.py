"""The SEIKO bus protocol, version 1: key expressions, binary frames, JSON replies (``docs/protocol.md``).

Pure Python (struct + numpy): no Zenoh here, so clients and tests can share it.

- :class:`Keys`: every key expression under a prefix (``seiko`` by default).
- :class:`SensorLayout`: the sensor frame ``P/robot/sensors`` (``b"SKS1"``) and the command frame
  ``P/robot/commands`` (``b"SKC1"``): a 24-byte little-endian header ``<4sIIId`` (magic, ``seq``,
  ``epoch``, ``flags``, ``time`` s) then float64 values. Packing writes into one preallocated buffer.
- :func:`ok_reply` / :func:`error_reply`: the JSON replies of every queryable.
- the JSON messages as pydantic models (:mod:`server.messages`, re-exported here): ``ControlState``,
  ``Reply``, ``ControlEvent``, ``RecorderStatus``, ``RobotDescription``, ``WorldMessage``,
  ``ControlInfo``.

Units are SI (rad, rad/s, N, N·m, s); frames and quaternion order (``xyzw``) follow
``docs/conventions.md``.
"""

from __future__ import annotations

import json
import math
import re
import struct
from dataclasses import dataclass

import numpy as np

from seiko_teleop.server.messages import (  # noqa: F401 - the typed messages are part of the protocol's surface
    MESSAGES,
    ContactMessage,
    ControlEvent,
    ControlInfo,
    ControlState,
    EffectorInfo,
    EffectorMessage,
    RecorderStatus,
    Reply,
    ReplyError,
    RobotDescription,
    SensorLayoutDescription,
    SolverMessage,
    WorldMessage,
)

PROTOCOL = 1
DEFAULT_PREFIX = "seiko"
DEFAULT_PORT = 7448                 # the hub's TCP port on loopback (7447 is left to a zenohd router)
HEADER = struct.Struct("<4sIIId")   # magic, seq, epoch, flags, time (s): 24 bytes
SENSOR_MAGIC, COMMAND_MAGIC = b"SKS1", b"SKC1"
FLAG_HOLDING, FLAG_FELL = 1, 2      # sensor-frame flags (bit mask)
STATE_RATE_HZ = 50.0
LINK_TIMEOUT_S = 0.05               # a stream silent this long is lost / stale
NODES = ("robot", "control", "api", "recorder", "web")
ERROR_KINDS = ("invalid", "refused", "unavailable", "not_found")   # → HTTP 422, 409, 503, 404
RERUN_GRPC_PORT, RERUN_WEB_PORT = 9876, 9090   # the recorder's live Rerun stream (``--rerun-serve``)


def rerun_urls(grpc_port: int = RERUN_GRPC_PORT, web_port: int = RERUN_WEB_PORT,
               host: str = "127.0.0.1") -> tuple[str, str]:
    """The live Rerun stream's gRPC URL (for ``rerun URL``) and the page of the web viewer bundled
    in the rerun-sdk wheel, connected to it (``?url=``, ``+`` escaped as Rerun prints it)."""
    grpc = f"rerun+http://{host}:{grpc_port}/proxy"
    return grpc, f"http://{host}:{web_port}/?url={grpc.replace('+', '%2B')}"


class Keys:
    """The key expressions of one deployment (``prefix`` without a trailing slash)."""

    def __init__(self, prefix: str = DEFAULT_PREFIX):
        p = prefix.strip("/")
        if not p or any(c in p for c in "*$#?"):
            raise ValueError(f"prefix: {prefix!r} is not a plain key expression")
        self.prefix = p
        self.robot_info = f"{p}/robot/info"           # queryable, JSON
        self.robot_world = f"{p}/robot/world"         # queryable, JSON
        self.robot_mesh = f"{p}/robot/mesh"           # queryable: JSON {"uri"} → mesh bytes
        self.robot_request = f"{p}/robot/request"     # queryable, JSON: disturbance, reset
        self.robot_sensors = f"{p}/robot/sensors"     # 500 Hz, binary
        self.robot_commands = f"{p}/robot/commands"   # 500 Hz, binary
        self.robot_truth = f"{p}/robot/truth"         # 50 Hz, JSON
        self.robot_status = f"{p}/robot/status"       # 10 Hz + on change, JSON
        self.control_state = f"{p}/control/state"     # 50 Hz, JSON
        self.control_command = f"{p}/control/command"  # queryable, JSON
        self.control_info = f"{p}/control/info"       # queryable, JSON
        self.control_session = f"{p}/control/session"     # on command, JSON: the control session's stream
        self.control_session_log = f"{p}/control/session/log"   # queryable, JSON: its messages again, by seq
        self.control_events = f"{p}/control/events"   # on event, JSON
        self.recorder_request = f"{p}/recorder/request"  # queryable, JSON: start, stop, status
        self.recorder_status = f"{p}/recorder/status"  # 1 Hz + on change, JSON
        self.alive_all = f"{p}/alive/**"

    def alive(self, node: str) -> str:
        """Liveliness token of a node (``robot``, ``control``, ``api``, ``recorder``, ``web``…)."""
        return f"{self.prefix}/alive/{node}"

    def node_of(self, alive_key: str) -> str:
        """The node name of a liveliness key ``P/alive/<node>``."""
        return str(alive_key).rsplit("/", 1)[-1]


# --- binary frames -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Field:
    """One block of float64 values in a sensor frame: ``offset`` in bytes from the frame start."""

    name: str
    offset: int
    size: int


class SensorLayout:
    """Where each sensor value sits in a ``SKS1`` frame, and the ``SKC1`` command frame of ``n`` joints.

    ``effectors``: ``[(name, size)]`` in the robot's effector order (6 for a plane contact in the
    sole frame, 3 for a point contact in the hand contact frame).
    """

    def __init__(self, n: int, effectors: list[tuple[str, int]]):
        self.n = int(n)
        self.effectors = [(str(a), int(b)) for a, b in effectors]
        blocks = [("joint_positions", n), ("joint_velocities", n), ("joint_torques", n)]
        blocks += [(f"wrench.{name}", size) for name, size in self.effectors]
        blocks += [("imu_quaternion", 4), ("imu_angular_velocity", 3)]
        self.fields: list[Field] = []
        off = HEADER.size
        for name, size in blocks:
            self.fields.append(Field(name, off, size))
            off += 8 * size
        self.values = (off - HEADER.size) // 8            # float64 values after the header
        self.sensor_bytes = off
        self.command_bytes = HEADER.size + 8 * self.n
        self.slices = {f.name: slice((f.offset - HEADER.size) // 8, (f.offset - HEADER.size) // 8 + f.size)
                       for f in self.fields}

    @classmethod
    def from_robot(cls, robot) -> SensorLayout:
        return cls(robot.n, [(name, e.size) for name, e in robot.effectors.items()])

    @classmethod
    def from_info(cls, info: dict) -> SensorLayout:
        """From the ``P/robot/info`` JSON (``joint_names`` and ``effectors``)."""
        return cls(len(info["joint_names"]), [(e["name"], e["size"]) for e in info["effectors"]])

    def describe(self) -> dict:
        """The ``sensor_layout`` entry of ``P/robot/info``: header and fields with byte offsets."""
        return {"header": {"format": HEADER.format, "bytes": HEADER.size,
                           "fields": ["magic", "seq", "epoch", "flags", "time"]},
                "sensor_bytes": self.sensor_bytes, "command_bytes": self.command_bytes,
                "fields": [{"name": f.name, "offset": f.offset, "size": f.size} for f in self.fields]}


class FrameWriter:
    """A preallocated frame: fill :attr:`values` in place, then :meth:`pack` the header and take bytes."""

    def __init__(self, magic: bytes, n_values: int):
        self.magic = magic
        self.buffer = bytearray(HEADER.size + 8 * n_values)
        self.values = np.frombuffer(self.buffer, dtype="<f8", offset=HEADER.size)

    def pack(self, seq: int, epoch: int, flags: int, time: float) -> bytes:
        HEADER.pack_into(self.buffer, 0, self.magic, seq & 0xFFFFFFFF, epoch & 0xFFFFFFFF, flags, time)
        return bytes(self.buffer)


@dataclass
class Frame:
    """A decoded frame: header fields and a read-only float64 view of the values."""

    seq: int
    epoch: int
    flags: int
    time: float           # s
    values: np.ndarray


class FrameError(ValueError):
    """A frame of the wrong kind or size."""


def read_frame(payload: bytes, magic: bytes, n_values: int) -> Frame:
    """Decode a ``SKS1``/``SKC1`` frame; :class:`FrameError` if the magic or size is wrong."""
    if len(payload) != HEADER.size + 8 * n_values:
        raise FrameError(f"frame of {len(payload)} bytes, expected {HEADER.size + 8 * n_values}")
    got, seq, epoch, flags, t = HEADER.unpack_from(payload, 0)
    if got != magic:
        raise FrameError(f"magic {got!r}, expected {magic!r}")
    return Frame(seq, epoch, flags, t, np.frombuffer(payload, dtype="<f8", offset=HEADER.size))


# --- JSON ----------------------------------------------------------------------------------------
def finite(x: float) -> float | None:
    """JSON has no NaN: non-finite numbers are sent as null."""
    x = float(x)
    return x if math.isfinite(x) else None


def floats(v) -> list:
    """A numpy vector or matrix as nested lists of floats (non-finite → null)."""
    a = np.asarray(v, float)
    if a.ndim == 0:
        return finite(a)
    if not np.all(np.isfinite(a)):
        return [floats(x) for x in a]
    return a.tolist()


def dumps(obj: dict) -> bytes:
    """Compact JSON bytes; a non-finite number becomes null (the protocol carries no NaN)."""
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:
        return json.dumps(_sanitize(obj), separators=(",", ":"), allow_nan=False).encode()


def _sanitize(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _sanitize(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_sanitize(v) for v in obj]
    return obj


def ok_reply(kind: str, result: dict | None = None) -> dict:
    """The reply to an accepted request (:class:`server.messages.Reply`)."""
    return Reply(ok=True, protocol=PROTOCOL, type=kind, result=result or {}).to_json()


def error_reply(field: str, message: str, kind: str = "invalid", command: str | None = None) -> dict:
    """``kind``: ``invalid`` (fails the rules; HTTP 422), ``refused`` (conflicts with the current
    state; 409), ``unavailable`` (a node is not reachable; 503), ``not_found`` (404)."""
    if kind not in ERROR_KINDS:
        raise ValueError(f"kind: {kind!r} not one of {ERROR_KINDS}")
    return Reply(ok=False, protocol=PROTOCOL, type=command,
                 error=ReplyError(field=field, message=message, kind=kind)).to_json()


def protocol_ok(version) -> bool:
    """Whether a message's ``protocol`` value is this protocol: the integer 1 exactly (``true``,
    ``1.0`` and ``"1"`` are not versions)."""
    return type(version) is int and version == PROTOCOL


def check_protocol(obj: dict) -> dict | None:
    """An error reply when a JSON object declares an incompatible ``protocol``; None when fine."""
    version = obj.get("protocol", PROTOCOL) if isinstance(obj, dict) else PROTOCOL
    if not protocol_ok(version):
        return error_reply("protocol", f"this node speaks protocol {PROTOCOL} (an integer), got {version!r}",
                           command=obj.get("type") if isinstance(obj.get("type"), str) else None)
    return None


MAX_JSON_DEPTH = 32         # nesting levels of a bus JSON message (commands need 3)


def loads(raw: bytes | str):
    """Decode a bus JSON message; :class:`ValueError` with a plain reason when it is not JSON or is
    nested deeper than :data:`MAX_JSON_DEPTH` levels (checked on the text, before Python recurses)."""
    text = raw.decode("utf-8") if isinstance(raw, bytes | bytearray) else raw
    depth = 0
    for m in _BRACKETS.finditer(_STRINGS.sub('""', text)):
        depth += 1 if m.group() in "[{" else -1
        if depth > MAX_JSON_DEPTH:
            raise ValueError(f"JSON nested deeper than {MAX_JSON_DEPTH} levels")
    try:
        return json.loads(text)
    except RecursionError:
        raise ValueError(f"JSON nested deeper than {MAX_JSON_DEPTH} levels") from None


_STRINGS = re.compile(r'"(?:[^"\\]|\\.)*"')
_BRACKETS = re.compile(r"[\[\]{}]")
