"""The HTTP API served by a real uvicorn process, bridged to real robot and control nodes.

Property-based: request bodies are generated from the ``/openapi.json`` request-body schemas
(hypothesis strategies built from the JSON schemas, numbers bounded to values that keep the robot
standing), then mutated into invalid requests (NaN / inf as raw JSON, wrong types, unknown keys,
missing keys, non-object bodies, broken JSON, unknown effectors). Over 1000 requests: no 500, every
status in the set its kind allows, and the robot still standing afterwards.
"""

from __future__ import annotations

import json
import subprocess
import time
import urllib.parse
from http.client import HTTPConnection, HTTPException

import pytest
from conftest import FEET, RERUN_ONCE, WEIGHT_ABOVE_SENSORS, feet_force
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_live import Collector, assert_standing

from seiko_teleop.server import SEIKO_CLI
from seiko_teleop.server.nodes.harness import Deadline, LocalStack, free_port

pytestmark = [pytest.mark.timeout(420), pytest.mark.live, RERUN_ONCE]

HANDS = ("left_hand", "right_hand")
EFFECTOR_ROUTES = ("/api/targets/{effector}", "/api/velocity/{effector}", "/api/contacts/{effector}",
                   "/api/push/{effector}")
# numbers in valid requests: small moves, loads the feet can take, tiny disturbances
SAFE = {"delta": (-0.02, 0.02), "linear": (-0.02, 0.02), "angular": (-0.05, 0.05), "speed": (0.01, 0.2),
        "angular_speed": (0.05, 0.3), "duration": (0.01, 0.1), "force": (-5.0, 5.0), "torque": (-1.0, 1.0),
        "normal_force": (400.0, 460.0)}
LEAVE_OUT = {"position", "orientation", "normal"}      # absolute goals are not random-safe
VALID_EFFECTORS = {"/api/targets/{effector}": HANDS, "/api/velocity/{effector}": HANDS,
                   "/api/contacts/{effector}": FEET + HANDS, "/api/push/{effector}": FEET + HANDS}


_CONNECTIONS: dict[int, HTTPConnection] = {}


def http(port: int, method: str, path: str, body=None, raw: bytes | None = None, token: str | None = None):
    """``(status, decoded JSON or bytes)`` of one request (one kept-alive connection per port)."""
    data = raw if raw is not None else (json.dumps(body).encode() if body is not None else None)
    headers = {"Content-Type": "application/json"} if data is not None else {}
    if token is not None:
        headers["Authorization"] = f"Bearer {token}"
    for attempt in (0, 1):
        conn = _CONNECTIONS.get(port) or _CONNECTIONS.setdefault(port, HTTPConnection("127.0.0.1", port,
                                                                                                 timeout=15))
        try:
            conn.request(method, urllib.parse.quote(path), body=data, headers=headers)
            resp = conn.getresponse()
            status, content, ctype = resp.status, resp.read(), resp.getheader("content-type", "")
            break
        except (HTTPException, ConnectionError):
            conn.close()
            _CONNECTIONS.pop(port, None)
            if attempt:
                raise
    return status, (json.loads(content) if "json" in ctype and content else content)


@pytest.fixture(scope="module")
def stack(shared_stack):
    """The session's shared stack (tests/conftest.py): these tests command it and add API nodes of
    their own, never kill its nodes. The extra API nodes (one on a prefix nobody serves, one with a
    token) and the refused non-loopback start are launched at once, so that their start-up (seconds
    of imports) overlaps the property-based test instead of adding to it."""
    st = shared_stack
    st.lonely_port, st.token_port = free_port(), free_port()
    st.start("api", "--port", str(st.lonely_port), "--prefix", "nobody_here", name="lonely_api")
    token_file = st.log_dir / "api_token"                      # the token never on the command line (issue 15)
    token_file.write_text("s3cret\n")
    token_file.chmod(0o600)
    st.start("api", "--port", str(st.token_port), "--api-token-file", str(token_file), name="token_api")
    st.open_api = subprocess.Popen([*SEIKO_CLI, "api", "--host", "0.0.0.0", "--connect",
                                    st.endpoint, "--prefix", st.prefix], stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True, env={**st.env, "SEIKO_API_TOKEN": ""})
    yield st
    for name in ("lonely_api", "token_api"):
        if name in st.procs:
            st.stop(name)
    if st.open_api.poll() is None:
        st.open_api.kill()
    st.open_api.communicate()


@pytest.fixture(scope="module")
def openapi(stack):
    status, spec = http(stack.api_port, "GET", "/openapi.json")
    assert status == 200
    return spec


# --- strategies from the OpenAPI schemas ---------------------------------------------------------------
def from_schema(schema: dict, spec: dict, name: str = ""):
    """A hypothesis strategy for one JSON schema (the subset FastAPI emits for these models)."""
    if "$ref" in schema:
        return from_schema(spec["components"]["schemas"][schema["$ref"].rsplit("/", 1)[-1]], spec, name)
    if "anyOf" in schema:
        options = [s for s in schema["anyOf"] if not (name in LEAVE_OUT and s.get("type") != "null")]
        return st.one_of([from_schema(s, spec, name) for s in options])
    if "enum" in schema:
        values = [v for v in schema["enum"] if v != "kinematic"]         # the runner-only mode
        return st.sampled_from(values)
    if "const" in schema:
        return st.just(schema["const"])
    kind = schema.get("type")
    if kind == "object":
        props = {k: v for k, v in schema.get("properties", {}).items()}
        required = set(schema.get("required", []))
        return st.fixed_dictionaries({k: from_schema(v, spec, k) for k, v in props.items() if k in required},
                                     optional={k: from_schema(v, spec, k) for k, v in props.items()
                                               if k not in required and k not in LEAVE_OUT})
    if kind == "array":
        if "prefixItems" in schema:
            return st.tuples(*[from_schema(s, spec, name) for s in schema["prefixItems"]]).map(list)
        return st.lists(from_schema(schema.get("items", {}), spec, name), max_size=4)
    if kind in ("number", "integer"):
        lo, hi = SAFE.get(name, (-1.0, 1.0))
        lo = max(lo, schema.get("minimum", lo), schema.get("exclusiveMinimum", lo - 1) + 1e-3)
        return st.floats(lo, hi, allow_nan=False, allow_infinity=False)
    if kind == "boolean":
        return st.booleans()
    if kind == "string":
        if name == "body":
            return st.sampled_from(["torso", "base", "pelvis", "arm_left_4_link"])
        if "pattern" in schema:
            return st.from_regex(schema["pattern"], fullmatch=True).map(lambda s: "fuzz_" + s[:20])
        return st.text(max_size=12)
    if kind == "null":
        return st.none()
    return st.none()


def operations(spec: dict) -> list[tuple[str, dict | None]]:
    """``(path, body schema or None)`` of every POST operation."""
    out = []
    for path, item in spec["paths"].items():
        if "post" in item:
            body = item["post"].get("requestBody", {}).get("content", {}).get("application/json", {})
            out.append((path, body.get("schema")))
    return out


def _nan_text(body: dict, key: str) -> bytes:
    """The body as JSON with one number replaced by a bare NaN / Infinity token (what json.loads accepts)."""
    text = json.dumps({**body, key: "__X__"})
    return text.replace('"__X__"', "NaN").encode()


MUTATIONS = ("nan", "inf_list", "wrong_type", "unknown_key", "missing", "not_object", "broken_json",
             "unknown_effector", "huge")


def request_strategy(spec: dict):
    ops = [(p, s) for p, s in operations(spec) if p != "/api/scenario"]
    scenario_schema = dict(operations(spec))["/api/scenario"]

    @st.composite
    def one(draw):
        path, schema = draw(st.sampled_from(ops + [("/api/scenario", scenario_schema)]))
        effector = draw(st.sampled_from(VALID_EFFECTORS.get(path, ("",))))
        url = path.replace("{effector}", effector)
        body = draw(from_schema(schema, spec)) if schema else None
        body = body if isinstance(body, dict) else ({} if schema else None)
        if schema is None:                                           # no body (recording/stop): nothing to mutate
            return "valid", url, None, None
        mutate = path == "/api/scenario" or draw(st.booleans())      # a valid reset takes seconds: never sent
        if not mutate:
            if path == "/api/contacts/{effector}":      # no-op toggles only: feet stay on, hands stay off
                body = {**body, "enabled": effector in FEET}
            return "valid", url, body, None
        m = draw(st.sampled_from(MUTATIONS))
        keys = [k for k, v in (body or {}).items() if isinstance(v, (int, float, list)) and not isinstance(v, bool)]
        if m == "nan" and keys:                     # (the body slot: the unmutated body, for the checks; raw is sent)
            return m, url, body, _nan_text(body, draw(st.sampled_from(keys)))
        if m == "inf_list" and keys:
            return m, url, body, json.dumps({**body, keys[0]: "__X__"}).replace('"__X__"', "[Infinity, 0, 0]").encode()
        if m == "wrong_type" and body:
            key = draw(st.sampled_from(sorted(body)))
            wrong = [1, {"a": 1}, [True], True] if isinstance(body[key], str | None) else ["x", {"a": 1}, [True]]
            if not isinstance(body[key], bool):
                wrong.append(True)
            return m, url, {**body, key: draw(st.sampled_from(wrong))}, None
        if m == "huge" and keys:
            return m, url, None, json.dumps({**body, keys[0]: "__X__"}).replace('"__X__"', "1" + "0" * 400).encode()
        if m == "missing" and schema and body:
            return m, url, {}, None
        if m == "not_object":
            return m, url, draw(st.sampled_from([[1, 2], 3.5, "text", False])), None
        if m == "broken_json":
            return m, url, None, b'{"normal_force": 4'
        if m == "unknown_effector" and "{effector}" in path:
            return m, path.replace("{effector}", draw(st.sampled_from(["nose", "left_foot ", "LEFT_HAND", "x"]))), \
                body, None
        return "unknown_key", url, {**(body or {}), "surprise": 1}, None

    return one()


ROUTE_COMMANDS = (("/api/targets/", "move"), ("/api/velocity/", "velocity"), ("/api/contacts/", "contact"),
                  ("/api/push/", "push"), ("/api/controller", "controller"), ("/api/disturbance", "disturbance"),
                  ("/api/scenario", "reset"), ("/api/recording/start", "recording"))


def non_finite_error(url: str, original: dict, raw: bytes) -> tuple[str, str]:
    """The exact ``error.field`` and a text of ``error.message`` for a body whose one number or
    vector was replaced by NaN or ``[Infinity, 0, 0]``: the non-finite number itself is named
    (``move.speed``, ``move.delta[0]``: "finite"), a NaN for a vector or a list for a number by
    the key and the type wanted ("valid tuple", "valid number")."""
    sent = json.loads(raw)
    key = next(k for k in sent if json.dumps(sent[k]) != json.dumps(original.get(k)))
    cmd = next(c for prefix, c in ROUTE_COMMANDS if url.startswith(prefix))
    value, before = sent[key], original[key]
    if isinstance(value, list):
        return (f"{cmd}.{key}[0]", "finite") if isinstance(before, list) else (f"{cmd}.{key}", "valid number")
    return (f"{cmd}.{key}", "valid tuple") if isinstance(before, list) else (f"{cmd}.{key}", "finite")


ALLOWED = {"valid": {200, 409, 422, 503}, "unknown_effector": {404}, "missing": {200, 404, 409, 422},
           "not_object": {404, 409, 422}}


@pytest.mark.slow          # 1050 requests
def test_property_based_requests_from_the_openapi_schema(stack, openapi):
    seen: dict[str, int] = {}
    statuses: dict[int, int] = {}

    @settings(max_examples=1050, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(request_strategy(openapi))
    def run(case):
        kind, url, body, raw = case
        status, reply = http(stack.api_port, "POST", url, body=body, raw=raw)
        seen[kind] = seen.get(kind, 0) + 1
        statuses[status] = statuses.get(status, 0) + 1
        assert status != 500, (case, reply)
        assert status in ALLOWED.get(kind, {404, 422}), (case, status, reply)
        if status != 200:
            assert reply["ok"] is False and isinstance(reply["error"]["field"], str) and reply["error"]["message"]
        if status == 503:
            assert reply["error"]["field"] in ("robot_link", "control"), reply   # a stall of the shared machine
        if kind == "nan" or kind == "inf_list":
            field, text = non_finite_error(url, body, raw)
            assert status == 422 and reply["error"]["kind"] == "invalid", (case, status, reply)
            assert reply["error"]["field"] == field and text in reply["error"]["message"], (case, field, text, reply)

    run()
    total = sum(seen.values())
    assert total >= 1000, seen
    assert seen["valid"] >= 300 and statuses.get(200, 0) >= 150, (seen, statuses)
    assert statuses.get(422, 0) >= 300, statuses
    # leave the feet out of pushing mode, stop any recording, then the robot must still stand
    for foot in FEET:
        assert http(stack.api_port, "POST", f"/api/push/{foot}", {"normal_force": None})[0] in (200, 503)
    http(stack.api_port, "POST", "/api/recording/stop")
    with stack.client() as bus:
        state = stack.wait_state(bus, lambda s: s["robot_link"] == "ok" and not s["fell"], timeout=10)
        assert all(state["contacts"][n]["enabled"] for n in FEET)
        time.sleep(2.0)
        c = Collector(bus, bus.keys.control_state, bus.keys.robot_truth)
        time.sleep(3.0)
        c.close()
        assert_standing(c.json(bus.keys.control_state), c.json(bus.keys.robot_truth), 3.0)


def test_field_level_422_messages(stack):
    port = stack.api_port
    s, r = http(port, "POST", "/api/push/left_foot", {"normal_force": "heavy"})
    assert s == 422 and r["error"]["field"] == "push.normal_force" and r["error"]["kind"] == "invalid"
    s, r = http(port, "POST", "/api/push/left_foot", {"normal_force": 5000})
    assert s == 422 and r["error"] == {"field": "push.normal_force", "kind": "invalid",
                                       "message": "5000.0 N is outside left_foot's bounds [100.0, 1000.0] N"}
    s, r = http(port, "POST", "/api/targets/left_hand", raw=b'{"delta": [0, NaN, 0]}')
    assert s == 422 and r["error"]["field"] == "move.delta[1]"
    s, r = http(port, "POST", "/api/targets/left_hand", {"delta": [0, 0, 0.01], "colour": "red"})
    assert s == 422 and r["error"] == {"field": "move.colour", "message": "unknown key", "kind": "invalid"}
    s, r = http(port, "POST", "/api/targets/left_hand", {"delta": [0, 0, 0.01], "position": [0.3, 0.3, 1.0]})
    assert s == 422 and r["error"]["field"] == "move" and "not both" in r["error"]["message"]
    s, r = http(port, "POST", "/api/targets/left_hand", {"delta": [0, 0, 0.01], "speed": 3})
    assert s == 422 and r["error"]["field"] == "move.speed" and "0.2 m/s" in r["error"]["message"]
    s, r = http(port, "POST", "/api/controller", {"mode": "kinematic"})
    assert s == 422 and r["error"]["field"] == "controller.mode"
    s, r = http(port, "POST", "/api/disturbance", {"body": "tail", "force": [1, 0, 0], "duration": 0.1})
    assert s == 422 and r["error"]["field"] == "disturbance.body"
    s, r = http(port, "POST", "/api/contacts/left_foot", {"enabled": "yes"})
    assert s == 422 and r["error"]["field"] == "contact.enabled"
    s, r = http(port, "POST", "/api/velocity/left_hand", {"linear": [0, 0, 0.01], "duration": 5.0})
    assert s == 422 and r["error"]["field"] == "velocity.duration" and "at most 1.0 s" in r["error"]["message"]


def test_refusals_404_and_409(stack):
    port = stack.api_port
    s, r = http(port, "POST", "/api/push/left_hand", {"normal_force": 20.0})
    assert s == 409 and r["error"]["field"] == "push.effector" and "not an enabled contact" in r["error"]["message"]
    s, r = http(port, "POST", "/api/targets/left_foot", {"delta": [0, 0, 0.01]})
    assert s == 409 and r["error"]["field"] == "move.effector"
    s, r = http(port, "POST", "/api/targets/tentacle", {"delta": [0, 0, 0.01]})
    assert s == 404 and r["error"]["field"] == "effector" and "tentacle" in r["error"]["message"]
    s, r = http(port, "POST", "/api/scenario", {"scenario": "no_such_scenario"})
    assert s == 404 and r["error"]["field"] == "reset.scenario"
    s, r = http(port, "GET", "/api/recordings/nothing_here")
    assert s == 404 and r["error"]["field"] == "name"
    s, r = http(port, "GET", "/api/recordings/../../etc/passwd")
    assert s == 404


def test_valid_commands_are_accepted_and_reach_the_state(stack):
    port = stack.api_port
    s, r = http(port, "POST", "/api/push/left_foot", {"normal_force": 430.0})
    assert s == 200 and r["ok"] and r["type"] == "push"
    # the API serves the latest state it heard on the bus: the first one published after the command
    # carries it (a GET right after the reply may still get the one before it)
    deadline = Deadline(10.0)
    while True:
        s, state = http(port, "GET", "/api/state")
        if s == 200 and state["contacts"]["left_foot"]["push_force"] == 430.0 or deadline.expired():
            break
        deadline.sleep(0.02)
    assert s == 200 and state["contacts"]["left_foot"]["push_force"] == 430.0, deadline
    assert http(port, "POST", "/api/push/left_foot", {"normal_force": None})[0] == 200
    s, r = http(port, "POST", "/api/controller", {"mode": "seiko"})
    assert s == 200 and r["type"] == "controller"
    s, r = http(port, "POST", "/api/disturbance", {"body": "torso", "force": [10, 0, 0], "duration": 0.05})
    assert s == 200 and r["result"]["body"] == "torso"
    s, r = http(port, "POST", "/api/velocity/left_hand", {"linear": [0, 0, 0.01]})    # duration: 0.2 s
    assert s == 200 and r["type"] == "velocity"
    s, h = http(port, "GET", "/api/health")
    assert s == 200 and {"robot", "control", "api", "recorder"} <= set(h["nodes"]) and h["control"] is True
    s, html = http(port, "GET", "/docs")
    assert s == 200 and b"swagger" in html.lower()
    s, names = http(port, "GET", "/api/scenarios")
    assert s == 200 and "hand_push" in [n["name"] for n in names]


def test_recordings_are_listed_and_downloaded(stack):
    port = stack.api_port
    s, r = http(port, "POST", "/api/recording/start", {"name": "api_rec"})
    assert s == 200 and r["result"]["name"] == "api_rec", r
    time.sleep(1.5)
    s, r = http(port, "POST", "/api/recording/start", {"name": "second"})
    assert s == 409 and r["error"]["field"] == "recording.action"
    s, r = http(port, "POST", "/api/recording/stop")
    assert s == 200 and r["result"]["samples"] > 30
    s, listing = http(port, "GET", "/api/recordings")
    entry = next(e for e in listing if e["name"] == "api_rec")
    s, data = http(port, "GET", "/api/recordings/api_rec")
    assert s == 200 and len(data) == entry["bytes"] == (stack.recordings / "api_rec.rrd").stat().st_size
    assert http(port, "POST", "/api/recording/stop")[0] == 409


def test_503_when_the_control_node_is_not_reachable(stack):
    port = stack.lonely_port
    LocalStack.wait_port(port, 60)
    s, r = http(port, "POST", "/api/push/left_foot", {"normal_force": 430.0})
    assert s == 503 and r["error"]["field"] == "control" and r["error"]["kind"] == "unavailable"
    s, r = http(port, "GET", "/api/state")
    assert s == 503
    s, h = http(port, "GET", "/api/health")
    assert s == 200 and h["ok"] is False and h["control"] is False
    stack.stop("lonely_api")


def test_token_rule(stack):
    _, stderr = stack.open_api.communicate(timeout=60)
    assert stack.open_api.returncode == 2 and "not a loopback address" in stderr and "--api-token" in stderr
    port = stack.token_port
    LocalStack.wait_port(port, 60)
    s, r = http(port, "POST", "/api/push/left_foot", {"normal_force": 430.0})
    assert s == 401 and r["error"]["field"] == "authorization"
    assert http(port, "POST", "/api/push/left_foot", {"normal_force": 430.0}, token="wrong")[0] == 401
    s, r = http(port, "POST", "/api/push/left_foot", {"normal_force": None}, token="s3cret")
    assert s == 200 and r["ok"]
    assert http(port, "GET", "/api/state")[0] == 401             # reads need the token too (issue 15)
    assert http(port, "GET", "/api/state", token="s3cret")[0] == 200
    stack.stop("token_api")


def test_robot_still_standing_after_the_api_tests(stack):
    with stack.client() as bus:
        state = stack.wait_state(bus, lambda s: s["robot_link"] == "ok", timeout=10)
        assert abs(feet_force(state) - WEIGHT_ABOVE_SENSORS) < 0.02 * WEIGHT_ABOVE_SENSORS
        assert not state["fell"] and state["mode"] == "seiko"
