"""The HTTP API (FastAPI; OpenAPI at ``/docs``): a bus client that turns requests into teleop commands.

The API is not in the control loop: every write becomes one ``P/control/command`` query and the
control node's reply decides the status — ``invalid`` → 422, ``refused`` (conflicts with the
current state, e.g. a push on a free effector) → 409, ``not_found`` → 404, no answer or
``unavailable`` → 503. Request bodies are the scenario event models without ``effector`` (it is in
the path), unknown keys forbidden, numbers finite; an unknown effector is a 404.

Every error body is ``{"ok": false, "error": {"field", "message", "kind"}}`` (a 422 from the body
schema also carries FastAPI's ``detail`` list). With a token (``--api-token`` or
``SEIKO_API_TOKEN``) every write needs ``Authorization: Bearer <token>`` (401 otherwise).
"""

from __future__ import annotations

import hmac
import json
import re
import threading
import time
from collections import deque
from pathlib import Path
from typing import Annotated

import zenoh
from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response
from pydantic import BaseModel, ConfigDict, create_model

from server.nodes.commands import (
    RECORDING_NAME,
    CommandRejected,
    ControllerCommand,
    DisturbanceCommand,
    RecordingCommand,
    ResetCommand,
    VelocityCommand,
    field_path,
    parse_command,
)
from server.protocol import PROTOCOL
from server.scenario import Contact, Move, Push, RobotInfo, list_scenarios

STATUS = {"invalid": 422, "refused": 409, "not_found": 404, "unavailable": 503}
STATE_MAX_AGE = 1.0             # s: an older state means the control node is gone


def body_model(name: str, base: type[BaseModel], exclude=("effector", "type")) -> type[BaseModel]:
    """The request body of a command: ``base``'s fields without ``exclude``, extra keys forbidden."""
    fields = {k: (f.annotation, f) for k, f in base.model_fields.items() if k not in exclude}
    return create_model(name, __config__=ConfigDict(extra="forbid", allow_inf_nan=False), __doc__=base.__doc__,
                        **fields)


TargetBody = body_model("TargetBody", Move)
VelocityBody = body_model("VelocityBody", VelocityCommand)   # duration: default 0.2 s, ≤ 1 s
ContactBody = body_model("ContactBody", Contact)
PushBody = body_model("PushBody", Push)
ControllerBody = body_model("ControllerBody", ControllerCommand)
DisturbanceBody = body_model("DisturbanceBody", DisturbanceCommand)
ScenarioBody = body_model("ScenarioBody", ResetCommand)
RecordingStartBody = body_model("RecordingStartBody", RecordingCommand, exclude=("type", "action"))
ROUTE_TYPES = {"/api/targets/{effector}": "move", "/api/velocity/{effector}": "velocity",
               "/api/contacts/{effector}": "contact", "/api/push/{effector}": "push",
               "/api/controller": "controller", "/api/disturbance": "disturbance", "/api/scenario": "reset",
               "/api/recording/start": "recording"}


def error(status: int, field: str, message: str, kind: str, **extra) -> JSONResponse:
    return JSONResponse({"ok": False, "protocol": PROTOCOL, "error": {"field": field, "message": message,
                                                                       "kind": kind}, **extra}, status_code=status)


class Bridge:
    """The API's bus side: the latest state, recent events, live nodes, and command queries."""

    def __init__(self, bus):
        self.bus, self.keys = bus, bus.keys
        self.state_raw, self.state_time = None, 0.0
        self.events: deque = deque(maxlen=200)
        self.nodes: set[str] = set()
        self._lock = threading.Lock()
        s = bus.session
        self._subs = [s.declare_subscriber(self.keys.control_state, self._on_state),
                      s.declare_subscriber(self.keys.control_events,
                                           lambda smp: self.events.append(smp.payload.to_bytes())),
                      s.liveliness().declare_subscriber(self.keys.alive_all, self._on_alive, history=True)]

    def _on_state(self, sample) -> None:          # Zenoh callback: copy only
        self.state_raw, self.state_time = sample.payload.to_bytes(), time.monotonic()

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

    def command(self, obj: dict, timeout: float = 5.0) -> dict | None:
        return self.bus.request(self.keys.control_command, obj, timeout=timeout)


def create_app(bridge: Bridge, *, robot: RobotInfo, token: str | None = None,
               recordings_dir: Path = Path("out/recordings")) -> FastAPI:
    """The FastAPI application. ``robot`` gives the effector names (404 for others)."""
    app = FastAPI(title="SEIKO Teleop API", version=f"protocol {PROTOCOL}",
                  description="Teleoperation commands and state over the SEIKO bus (docs/protocol.md).")
    app.state.effectors = list(robot.effectors)
    recordings_dir = Path(recordings_dir)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError):
        errs = exc.errors()
        route = request.scope.get("route")
        kind = ROUTE_TYPES.get(getattr(route, "path", ""), "")
        first = errs[0] if errs else {"loc": (), "msg": "invalid request"}
        loc = tuple(first.get("loc", ()))
        loc = loc[1:] if loc[:1] == ("body",) else loc
        field = field_path(((kind,) if kind else ()) + loc) if loc or kind else "body"
        detail = [{k: e[k] for k in ("loc", "msg", "type") if k in e} for e in errs]
        msg = "unknown key" if first.get("type") == "extra_forbidden" else first.get("msg", "invalid")
        return error(422, field, msg, "invalid", detail=detail)

    def authorise(request: Request) -> None:
        if token is None:
            return
        given = request.headers.get("authorization", "")
        if not hmac.compare_digest(given.encode(), f"Bearer {token}".encode()):
            raise _Unauthorised()

    @app.exception_handler(_Unauthorised)
    async def _unauthorised(request: Request, exc: _Unauthorised):
        return error(401, "authorization", "a valid 'Authorization: Bearer <token>' header is required for writes",
                     "invalid")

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

    @app.exception_handler(_NotFound)
    async def _not_found(request: Request, exc: _NotFound):
        return error(404, exc.field, exc.message, "not_found")

    writes = [Depends(authorise)]

    @app.get("/api/health", summary="Who is on the bus and whether the robot link is up")
    def health():
        raw = bridge.state()
        state = json.loads(raw) if raw else None
        link = state.get("robot_link") if state else None
        nodes = bridge.alive()
        return {"ok": bool(state) and link == "ok", "protocol": PROTOCOL, "nodes": sorted(nodes),
                "control": state is not None, "robot_link": link,
                "state_age_s": None if not bridge.state_time else time.monotonic() - bridge.state_time}

    @app.get("/api/state", summary="The latest control state (docs/protocol.md, P/control/state)")
    def state():
        raw = bridge.state()
        if raw is None:
            return error(503, "control", "no control state in the last second (is `seiko control` running?)",
                         "unavailable")
        return Response(raw, media_type="application/json")

    @app.get("/api/events", summary="The last control events (at most 200)")
    def events():
        return [json.loads(e) for e in list(bridge.events)]

    @app.get("/api/scenarios", summary="The shipped scenarios (names for POST /api/scenario)")
    def scenarios():
        return [{"name": s.name, "description": s.description} for s in list_scenarios()]

    @app.post("/api/targets/{effector}", dependencies=writes, summary="Move a free effector's pose goal")
    def target(effector: Effector, body: TargetBody):
        return send({"type": "move", "effector": effector, **_plain(body)})

    @app.post("/api/velocity/{effector}", dependencies=writes, summary="Stream a twist (renew within 0.2 s)")
    def velocity(effector: Effector, body: VelocityBody):
        return send({"type": "velocity", "effector": effector, **_plain(body)})

    @app.post("/api/contacts/{effector}", dependencies=writes, summary="Enable or disable a contact")
    def contact(effector: Effector, body: ContactBody):
        return send({"type": "contact", "effector": effector, **_plain(body)})

    @app.post("/api/push/{effector}", dependencies=writes, summary="Pushing mode: a normal force (N) or null")
    def push(effector: Effector, body: PushBody):
        return send({"type": "push", "effector": effector, **_plain(body, True)})

    @app.post("/api/controller", dependencies=writes, summary="Controller mode")
    def controller(body: ControllerBody):
        return send({"type": "controller", **_plain(body)})

    @app.post("/api/disturbance", dependencies=writes, summary="An external wrench on a robot link (simulation)")
    def disturbance(body: DisturbanceBody):
        return send({"type": "disturbance", **_plain(body)})

    @app.post("/api/scenario", dependencies=writes, summary="Reset the robot and the control stack")
    def scenario(body: ScenarioBody):
        return send({"type": "reset", **_plain(body, True)})

    @app.post("/api/recording/start", dependencies=writes, summary="Start recording to <name>.rrd")
    def recording_start(body: RecordingStartBody | None = None):
        return send({"type": "recording", "action": "start", **(_plain(body) if body else {})})

    @app.post("/api/recording/stop", dependencies=writes, summary="Stop the current recording")
    def recording_stop():
        return send({"type": "recording", "action": "stop"})

    @app.get("/api/recordings", summary="The recordings in the recordings directory")
    def recordings():
        files = sorted(recordings_dir.glob("*.rrd")) if recordings_dir.is_dir() else []
        return [{"name": p.stem, "file": p.name, "bytes": p.stat().st_size, "modified": p.stat().st_mtime}
                for p in files]

    @app.get("/api/recordings/{name}", summary="Download one recording (.rrd)")
    def recording(name: str):
        stem = name.removesuffix(".rrd")
        path = recordings_dir / f"{stem}.rrd"
        if not re.match(RECORDING_NAME, stem) or not path.is_file():
            return error(404, "name", f"no recording {name!r} (GET /api/recordings lists them)", "not_found")
        return FileResponse(path, media_type="application/octet-stream", filename=path.name)

    return app


class _Unauthorised(Exception):
    pass


def known_effector(request: Request, effector: str) -> str:
    """Path check, run before the body is validated: an unknown effector is a 404 whatever the body."""
    known = request.app.state.effectors
    if effector not in known:
        raise _NotFound("effector", f"unknown effector {effector!r}; known: {', '.join(known)}")
    return effector


Effector = Annotated[str, Depends(known_effector)]


class _NotFound(Exception):
    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field, self.message = field, message


def _plain(body: BaseModel, keep_none: bool = False) -> dict:
    """A body as JSON-ready fields (tuples → lists); None fields dropped unless ``keep_none``."""
    return body.model_dump(mode="json", exclude_none=not keep_none)
