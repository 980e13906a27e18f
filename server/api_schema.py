"""The HTTP API's response models and per-route response documentation (OpenAPI).

Every failure of every route is the error envelope :class:`ErrorBody`; :func:`responses` lists
each status a route can answer with its model, so that the OpenAPI document is the API
(``tests/test_api_contract.py`` checks it with Schemathesis).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictFloat, StrictInt, StrictStr, create_model

from seiko_teleop.server.nodes.commands import LIVE_MODES


class ErrorDetail(BaseModel):
    field: str = Field(description="dotted path of the offending field (push.normal_force), or where: "
                                   "authorization, body, path, method")
    message: str
    kind: Literal["invalid", "refused", "unavailable", "not_found"] = Field(
        description="invalid → 400/401/405/413/422, refused → 409, not_found → 404, unavailable → 503")


class ErrorBody(BaseModel):
    """Every error answer of the API."""

    ok: Literal[False]
    protocol: Literal[1]
    error: ErrorDetail
    detail: list[dict[str, Any]] | None = Field(None, description="a 422 from the body schema: FastAPI's list")


class CommandReply(BaseModel):
    """The control node's answer to an accepted command (docs/protocol.md, P/control/command)."""

    ok: Literal[True]
    protocol: Literal[1]
    type: str
    result: dict[str, Any]


class EventItem(BaseModel):
    """One control event as published on ``P/control/events``."""

    model_config = ConfigDict(extra="ignore")
    protocol: Literal[1]
    time: StrictFloat | StrictInt | None = Field(description="robot time (s), null before the first frame")
    level: StrictStr
    text: StrictStr


class HealthBody(BaseModel):
    ok: bool = Field(description="a fresh control state with the robot link up")
    protocol: Literal[1]
    nodes: list[str]
    control: bool
    robot_link: str | None
    bad_messages: int = Field(description="bus messages dropped as not protocol-1 JSON objects")
    state_age_s: float | None


class RecordingItem(BaseModel):
    name: str
    file: str
    bytes: int
    modified: float = Field(description="Unix time (s)")


DESCRIPTIONS = {200: "ok", 400: "a malformed request header", 401: "no valid token",
                404: "unknown effector, scenario, route or recording", 405: "method not allowed",
                409: "the command conflicts with the current state", 413: "body over 64 KiB",
                422: "the request breaks a rule (the field is named)", 503: "a node needed is not reachable"}


def responses(*codes: int, ok: str | None) -> dict:
    """OpenAPI ``responses`` for a route: each error code with :class:`ErrorBody`; 200 with
    :class:`CommandReply` when ``ok`` describes a command reply (``None``: the route's own model)."""
    out: dict = {}
    for code in codes:
        if code == 200:
            if ok is not None:
                out[200] = {"model": CommandReply, "description": ok}
        else:
            out[code] = {"model": ErrorBody, "description": DESCRIPTIONS[code]}
    out.setdefault(404, {"model": ErrorBody, "description": DESCRIPTIONS[404]})   # an unknown path
    out.setdefault(405, {"model": ErrorBody, "description": DESCRIPTIONS[405]})
    out.setdefault(400, {"model": ErrorBody, "description": DESCRIPTIONS[400]})
    return out


def narrow(model: type[BaseModel], schema_extra: dict | None = None, **fields) -> type[BaseModel]:
    """``model`` with some fields' types replaced (``name=(annotation, Field(...))``) and extra JSON
    schema keywords: the HTTP schema says what the control node would refuse anyway."""
    keep = {k: (f.annotation, f) for k, f in model.model_fields.items() if k not in fields}
    config = ConfigDict(**model.model_config, **({"json_schema_extra": schema_extra} if schema_extra else {}))
    return create_model(model.__name__, __config__=config, __doc__=model.__doc__, **fields, **keep)


def live_modes(model: type[BaseModel]) -> type[BaseModel]:
    """``model`` with ``mode`` narrowed to the live service's modes (the runner-only ``kinematic``
    is not schema-valid over HTTP)."""
    return narrow(model, mode=(Literal[LIVE_MODES], Field(description="controller mode")))


# The rules a JSON schema cannot say (they depend on the robot's configuration, the path's effector or
# a vector's norm): a schema-valid request may be refused with 422 naming one of these fields, and only
# these (tests/test_api_contract.py holds the API to it).
ROBOT_RULES = {
    "contact.normal": "a point contact's normal: a unit vector (norm 1 ± 0.001)",
    "push.normal_force": "within the effector's normal-force bounds (robot config, N)",
    "velocity.linear": "the norm within the effector's linear speed limit (m/s)",
    "velocity.angular": "the norm within the effector's angular speed limit (rad/s)",
    "move.orientation": "a unit quaternion [x, y, z, w] (norm 1 ± 0.001)",
    "move.position": "a goal within the effector's workspace (server/command_bounds.py)",
    "move.delta": "at most the effector's workspace diameter (m)",
    "disturbance.force": "the norm at most the robot's weight (N)",
    "disturbance.torque": "the norm at most the robot's weight × base height (N·m)",
    "disturbance.duration": "at most 60 s",
    "disturbance.body": "a link of the robot (URDF name or alias)",
    "reset.scenario": "a shipped scenario",
}
RULES_TEXT = "Beyond the schema: " + "; ".join(f"`{k}`: {v}" for k, v in ROBOT_RULES.items()) + "."
