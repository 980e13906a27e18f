"""The HTTP API (FastAPI; OpenAPI at ``/docs``): a bus client that turns requests into teleop commands.

The API is not in the control loop: every write becomes one ``P/control/command`` query and the
control node's reply decides the status — ``invalid`` → 422, ``refused`` (conflicts with the
current state, e.g. a push on a free effector) → 409, ``not_found`` → 404, no answer or
``unavailable`` → 503. Request bodies are the scenario event models without ``effector`` (it is in
the path), unknown keys forbidden, numbers finite; an unknown effector is a 404.

Every error body is ``{"ok": false, "protocol": 1, "error": {"field", "message", "kind"}}``
(:class:`ErrorBody`; a 422 from the body schema also carries FastAPI's ``detail`` list), FastAPI's
and Starlette's own errors (unknown route 404, wrong method 405, broken JSON 422) included. With a
token (``--api-token-file FILE`` or ``SEIKO_API_TOKEN``; :mod:`server.access`) every request —
reads, writes, downloads, the OpenAPI document — needs ``Authorization: Bearer <token>`` (401
otherwise), checked before the body is read; a body over 64 KiB is a 413.

Bus messages that are not what the protocol says (not JSON, not an object, a wrong ``protocol``)
are dropped on arrival and counted (``bad_messages`` in ``/api/health``): they never reach a reply.
"""


import enum
import json
import re
import threading
import time
from collections import deque
from pathlib import Path
from typing import Annotated

import zenoh
from fastapi import FastAPI, Request, Security
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.security import HTTPBearer
from pydantic import BaseModel, ConfigDict, Field, create_model
from starlette.exceptions import HTTPException as StarletteHTTPException

from seiko_teleop.server.access import MAX_BODY_BYTES, Gate
from seiko_teleop.server.api_schema import (
    RULES_TEXT,
    EventItem,
    HealthBody,
    RecordingItem,
    live_modes,
    narrow,
    responses,
)
from seiko_teleop.server.nodes.commands import (
    RECORDING_NAME,
    VELOCITY_DURATION,
    VELOCITY_MAX_DURATION,
    CommandRejected,
    ControllerCommand,
    DisturbanceCommand,
    RecordingCommand,
    ResetCommand,
    VelocityCommand,
    field_path,
    parse_command,
)
from seiko_teleop.server.protocol import PROTOCOL, protocol_ok
from seiko_teleop.server.scenario import Contact, Move, Positive, Push, RobotInfo, list_scenarios

STATUS = {"invalid": 422, "refused": 409, "not_found": 404, "unavailable": 503}
STATE_MAX_AGE = 1.0             # s: an older state means the control node is gone


def body_model(name: str, base: type[BaseModel], exclude=("effector", "type")) -> type[BaseModel]:
    """The request body of a command: ``base``'s fields without ``exclude``, extra keys forbidden."""
    fields = {k: (f.annotation, f) for k, f in base.model_fields.items() if k not in exclude}
    return create_model(name, __config__=ConfigDict(extra="forbid", allow_inf_nan=False), __doc__=base.__doc__,
                        **fields)


_GIVEN = {k: {"properties": {k: {"type": "array"}}, "required": [k]} for k in ("position", "delta", "orientation")}
TargetBody = narrow(body_model("TargetBody", Move), {     # one of position/delta/orientation; not position and delta
    "anyOf": list(_GIVEN.values()),
    "not": {"properties": {"position": {"type": "array"}, "delta": {"type": "array"}},
            "required": ["position", "delta"]}})
VelocityBody = narrow(body_model("VelocityBody", VelocityCommand),
                      duration=(Annotated[Positive, Field(le=VELOCITY_MAX_DURATION)], VELOCITY_DURATION))
ContactBody = body_model("ContactBody", Contact)
PushBody = body_model("PushBody", Push)
ControllerBody = live_modes(body_model("ControllerBody", ControllerCommand))
DisturbanceBody = narrow(body_model("DisturbanceBody", DisturbanceCommand),
                         body=(str, Field(min_length=1, max_length=200, description="a robot link (URDF name or "
                                                                                    "alias: torso, pelvis, base)")))
ScenarioBody = body_model("ScenarioBody", ResetCommand)
RecordingStartBody = body_model("RecordingStartBody", RecordingCommand, exclude=("type", "action"))
ROUTE_TYPES = {"/api/targets/{effector}": "move", "/api/velocity/{effector}": "velocity",
               "/api/contacts/{effector}": "contact", "/api/push/{effector}": "push",
               "/api/controller": "controller", "/api/disturbance": "disturbance", "/api/scenario": "reset",
               "/api/recording/start": "recording"}


def error(status: int, field: str, message: str, kind: str, headers=None, **extra) -> JSONResponse:
    """The error envelope (:class:`server.api_schema.ErrorBody`)."""
    return JSONResponse({"ok": False, "protocol": PROTOCOL, "error": {"field": field, "message": message,
                                                                       "kind": kind}, **extra},
                        status_code=status, headers=headers)


class Bridge:
    """The API's bus side: the latest state, recent events, live nodes, and command queries."""

    def __init__(self, bus):
        self.bus, self.keys = bus, bus.keys
        self.state_raw, self.state_time, self.state_obj = None, 0.0, None
        self.events: deque = deque(maxlen=200)
        self.bad_messages = 0                   # junk dropped from P/control/state and P/control/events
        self.nodes: set[str] = set()
        self._lock = threading.Lock()
        s = bus.session
        self._subs = [s.declare_subscriber(self.keys.control_state, self._on_state),
                      s.declare_subscriber(self.keys.control_events, self._on_event),
                      s.liveliness().declare_subscriber(self.keys.alive_all, self._on_alive, history=True)]

    def _decode(self, raw: bytes) -> dict | None:
        """A bus message as a protocol-1 JSON object, else None (and counted)."""
        try:
            obj = json.loads(raw)
        except (ValueError, RecursionError):
            obj = None
        if not isinstance(obj, dict) or not protocol_ok(obj.get("protocol")):
            self.bad_messages += 1
            return None
        return obj

    def _on_state(self, sample) -> None:          # Zenoh callback: decode, keep the latest valid one
        raw = sample.payload.to_bytes()
        state = self._decode(raw)
        if state is not None and isinstance(state.get("robot_link"), str | None):
            self.state_raw, self.state_time, self.state_obj = raw, time.monotonic(), state
        elif state is not None:
            self.bad_messages += 1

    def _on_event(self, sample) -> None:
        event = self._decode(sample.payload.to_bytes())
        if event is None:
            return
        try:
            self.events.append(EventItem.model_validate(event).model_dump())
        except ValueError:
            self.bad_messages += 1

    def _on_alive(self, sample) -> None:
        node = self.keys.node_of(sample.key_expr)
        with self._lock:
            (self.nodes.add if sample.kind == zenoh.SampleKind.PUT else self.nodes.discard)(node)

    def alive(self) -> set[str]:
        """The nodes holding a liveliness token: the subscriber's view, refreshed by a query."""
        try:
            nodes = self.bus.alive(timeout=0.5)
        except zenoh.ZError:
            nodes = set()
        with self._lock:
            self.nodes |= nodes
            return set(self.nodes) if not nodes else nodes

    def state(self) -> bytes | None:
        return self.state_raw if time.monotonic() - self.state_time < STATE_MAX_AGE else None

    def state_dict(self) -> dict | None:
        return self.state_obj if self.state() is not None else None

    def command(self, obj: dict, timeout: float = 5.0) -> dict | None:
        return self.bus.request(self.keys.control_command, obj, timeout=timeout)


def create_app(bridge: Bridge, *, robot: RobotInfo, token: str | None = None,
               recordings_dir: Path = Path("out/recordings"), max_body: int = MAX_BODY_BYTES):
    """The ASGI application: FastAPI behind :class:`server.access.Gate` (the token and the body
    limit). ``robot`` gives the effector names (the path parameter's enum; 404 for others); the
    FastAPI object is the result's ``.fastapi``."""
    bearer = [Security(HTTPBearer(auto_error=False, description="the token (server/access.py)"))] if token else []
    app = FastAPI(title="SEIKO Teleop API", version=f"protocol {PROTOCOL}", dependencies=bearer,
                  description="Teleoperation commands and state over the SEIKO bus (docs/protocol.md). "
                              + RULES_TEXT + (" Every request needs `Authorization: Bearer <token>`." if token else ""))
    app.state.effectors = list(robot.effectors)
    recordings_dir = Path(recordings_dir)
    Effector = enum.Enum("Effector", {n: n for n in robot.effectors}, type=str)   # noqa: N806 - a type
    Target = narrow(TargetBody, speed=(Annotated[Positive, Field(le=robot.max_speed)], 0.05),   # noqa: N806
                    angular_speed=(Annotated[Positive, Field(le=robot.max_angular_speed)], 0.3))

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError):
        errs = exc.errors()
        path_err = next((e for e in errs if tuple(e.get("loc", ()))[:2] == ("path", "effector")), None)
        if path_err is not None:            # an unknown effector: 404 whatever the body
            known = ", ".join(app.state.effectors)
            return error(404, "effector", f"unknown effector {path_err.get('input')!r}; known: {known}",
                         "not_found")
        route = request.scope.get("route")
        kind = ROUTE_TYPES.get(getattr(route, "path", ""), "")
        first = errs[0] if errs else {"loc": (), "msg": "invalid request"}
        loc = tuple(first.get("loc", ()))
        loc = loc[1:] if loc[:1] == ("body",) else loc
        if first.get("type") == "json_invalid":
            loc = ()
        field = field_path(((kind,) if kind else ()) + loc) if loc or kind else "body"
        detail = [{k: e[k] for k in ("loc", "msg", "type") if k in e} for e in errs]
        msg = "unknown key" if first.get("type") == "extra_forbidden" else first.get("msg", "invalid")
        if first.get("type") == "json_invalid":
            msg = f"the body is not valid JSON ({(first.get('ctx') or {}).get('error', 'parse error')})"
        msg = _bound_message(first, loc) or msg
        return error(422, field, msg, "invalid", detail=detail)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException):
        kind = "not_found" if exc.status_code == 404 else "invalid"
        field = {404: "path", 405: "method"}.get(exc.status_code, "request")
        return error(exc.status_code, field, str(exc.detail), kind, headers=getattr(exc, "headers", None))

    def send(obj: dict):
        try:
            parse_command(obj)            # the bus rules, here too: a 422 without a round trip
        except CommandRejected as exc:
            return error(STATUS.get(exc.kind, 422), exc.field, exc.message, exc.kind)
        reply = bridge.command(obj)
        if reply is None:
            return error(503, "control", "the control node did not answer (is `seiko control` running?)",
                         "unavailable")
        if not reply.get("ok"):
            e = reply.get("error") or {}
            kind = e.get("kind", "invalid")
            return error(STATUS.get(kind, 422), e.get("field", ""), e.get("message", ""), kind)
        return JSONResponse(reply)

    auth = (401,) if token else ()
    cmd = responses(200, 404, 409, 413, 422, 503, *auth, ok="the control node's reply")
    glob = responses(200, 409, 413, 422, 503, *auth, ok="the control node's reply")

    @app.get("/api/health", summary="Who is on the bus and whether the robot link is up",
             response_model=HealthBody, responses=responses(*auth, ok=None))
    def health():
        state = bridge.state_dict()
        link = state.get("robot_link") if state else None
        nodes = bridge.alive()
        return {"ok": bool(state) and link == "ok", "protocol": PROTOCOL, "nodes": sorted(nodes),
                "control": state is not None, "robot_link": link, "bad_messages": bridge.bad_messages,
                "state_age_s": None if not bridge.state_time else time.monotonic() - bridge.state_time}

    @app.get("/api/state", summary="The latest control state (docs/protocol.md, P/control/state)",
             responses={200: {"description": "the state message as published", "content": {
                 "application/json": {"schema": {"type": "object"}}}}, **responses(503, *auth, ok=None)})
    def state():
        raw = bridge.state()
        if raw is None:
            return error(503, "control", "no control state in the last second (is `seiko control` running?)",
                         "unavailable")
        return Response(raw, media_type="application/json")

    @app.get("/api/events", summary="The last control events (at most 200)", response_model=list[EventItem],
             responses=responses(*auth, ok=None))
    def events():
        return list(bridge.events)

    @app.get("/api/scenarios", summary="The shipped scenarios (names for POST /api/scenario)",
             responses=responses(*auth, ok=None))
    def scenarios() -> list[dict[str, str]]:
        return [{"name": s.name, "description": s.description} for s in list_scenarios()]

    @app.post("/api/targets/{effector}", summary="Move a free effector's pose goal", responses=cmd)
    def target(effector: Effector, body: Target):
        return send({"type": "move", "effector": effector.value, **_plain(body)})

    @app.post("/api/velocity/{effector}", summary="Stream a twist (renew within 0.2 s)", responses=cmd)
    def velocity(effector: Effector, body: VelocityBody):
        return send({"type": "velocity", "effector": effector.value, **_plain(body)})

    @app.post("/api/contacts/{effector}", summary="Enable or disable a contact", responses=cmd)
    def contact(effector: Effector, body: ContactBody):
        return send({"type": "contact", "effector": effector.value, **_plain(body)})

    @app.post("/api/push/{effector}", summary="Pushing mode: a normal force (N) or null", responses=cmd)
    def push(effector: Effector, body: PushBody):
        return send({"type": "push", "effector": effector.value, **_plain(body, True)})

    @app.post("/api/controller", summary="Controller mode", responses=glob)
    def controller(body: ControllerBody):
        return send({"type": "controller", **_plain(body)})

    @app.post("/api/disturbance", summary="An external wrench on a robot link (simulation)", responses=glob)
    def disturbance(body: DisturbanceBody):
        return send({"type": "disturbance", **_plain(body)})

    @app.post("/api/scenario", summary="Reset the robot and the control stack",
              responses=responses(200, 404, 413, 422, 503, *auth, ok="the control node's reply"))
    def scenario(body: ScenarioBody):
        return send({"type": "reset", **_plain(body, True)})

    @app.post("/api/recording/start", summary="Start recording to <name>.rrd", responses=glob)
    def recording_start(body: RecordingStartBody | None = None):
        return send({"type": "recording", "action": "start", **(_plain(body) if body else {})})

    @app.post("/api/recording/stop", summary="Stop the current recording", responses=glob)
    def recording_stop():
        return send({"type": "recording", "action": "stop"})

    @app.get("/api/recordings", summary="The recordings in the recordings directory",
             response_model=list[RecordingItem], responses=responses(*auth, ok=None))
    def recordings():
        files = sorted(recordings_dir.glob("*.rrd")) if recordings_dir.is_dir() else []
        return [{"name": p.stem, "file": p.name, "bytes": p.stat().st_size, "modified": p.stat().st_mtime}
                for p in files]

    @app.get("/api/recordings/{name}", summary="Download one recording (.rrd)",
             responses={200: {"description": "the .rrd file", "content": {"application/octet-stream": {
                 "schema": {"type": "string", "format": "binary"}}}}, **responses(404, *auth, ok=None)})
    def recording(name: str):
        stem = name.removesuffix(".rrd")
        path = recordings_dir / f"{stem}.rrd"
        if not re.fullmatch(RECORDING_NAME, stem) or not path.is_file():
            return error(404, "name", f"no recording {name!r} (GET /api/recordings lists them)", "not_found")
        return FileResponse(path, media_type="application/octet-stream", filename=path.name)

    gate = Gate(app, token, max_body)
    gate.fastapi = app
    return gate


UNITS = {"speed": "m/s", "angular_speed": "rad/s", "duration": "s", "normal_force": "N"}
BOUNDS = {"less_than_equal": ("le", "at most"), "less_than": ("lt", "below"),
          "greater_than_equal": ("ge", "at least"), "greater_than": ("gt", "above")}


def _bound_message(err: dict, loc: tuple) -> str | None:
    """A schema bound broken, in the words and units of the control node's own checks."""
    if err.get("type") not in BOUNDS:
        return None
    key, words = BOUNDS[err["type"]]
    unit = UNITS.get(str(loc[-1]) if loc else "", "")
    limit = (err.get("ctx") or {}).get(key)
    return f"{words} {limit} {unit}".rstrip() + f", got {err.get('input')!r}"


def _plain(body: BaseModel, keep_none: bool = False) -> dict:
    """A body as JSON-ready fields (tuples → lists); None fields dropped unless ``keep_none``."""
    return body.model_dump(mode="json", exclude_none=not keep_none)
