"""Junk on the bus never breaks the HTTP side, and malformed queries get a field-named answer.

Real processes on loopback: a hub, the control node, the recorder node and the API (uvicorn), with
a foreign Zenoh client putting what the protocol does not allow. Issue 15, item 6: before, one
``put("not json")`` on ``P/control/events`` made ``GET /api/events`` answer 500 (until 200 newer
events), junk on ``P/control/state`` made ``/api/health`` answer 500, deeply nested JSON on the
command queryable answered "internal error: RecursionError", ``protocol: true`` was taken for 1,
and the recorder took ``name: "x\\n"`` (a file name with a newline) and raised a TypeError on
``name: 123``.
"""

from __future__ import annotations

import json
import threading
import time
import urllib.request

import pytest

from seiko_teleop.server.nodes.harness import LocalStack, free_port

pytestmark = pytest.mark.timeout(240)


@pytest.fixture(scope="module")
def junk_stack(tmp_path_factory):
    with LocalStack(tmp_path_factory.mktemp("junk_logs")) as st:
        st.api_port = free_port()
        st.recordings = tmp_path_factory.mktemp("junk_recordings")
        st.start("control")
        st.start("recorder", "--recordings-dir", str(st.recordings), "--no-meshes")
        st.start("api", "--port", str(st.api_port), "--recordings-dir", str(st.recordings))
        LocalStack.wait_port(st.api_port, 90)
        with st.client() as bus:
            st.wait_alive(bus, "control", "recorder", "api", timeout=90)
            st.bus = bus
            yield st


def get(port: int, path: str):
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=10) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"null")


def raw_query(bus, key: str, payload: bytes) -> dict:
    for reply in bus.session.get(key, payload=payload, timeout=10):
        sample = reply.ok if reply.ok is not None else reply.err
        return json.loads(sample.payload.to_bytes())
    raise AssertionError(f"no reply on {key}")


@pytest.mark.parametrize("junk", [b"not json", b"[1, 2]", b'{"protocol": 1, "level": 3}', b"{" * 5000,
                                  b'{"protocol": true, "time": 1.0, "level": "INFO", "text": "x"}'])
def test_junk_events_leave_api_events_working(junk_stack, junk):
    st = junk_stack
    st.bus.session.put(st.bus.keys.control_events, junk)
    time.sleep(0.3)
    status, events = get(st.api_port, "/api/events")
    assert status == 200, events
    assert all(set(e) >= {"time", "level", "text"} and isinstance(e["text"], str) for e in events)
    status, health = get(st.api_port, "/api/health")
    assert status == 200 and health["bad_messages"] >= 1, health


@pytest.mark.parametrize("junk", [b"not json", b"[]", b'{"protocol": 1, "robot_link": 5}', b"\xff\xfe"])
def test_junk_state_leaves_api_health_working(junk_stack, junk):
    st = junk_stack
    stop = threading.Event()

    def flood():                          # faster than the control node's 50 Hz: often the latest message
        while not stop.is_set():
            st.bus.session.put(st.bus.keys.control_state, junk)
            time.sleep(0.001)
    thread = threading.Thread(target=flood, daemon=True)
    thread.start()
    try:
        answers = [get(st.api_port, "/api/health") for _ in range(20)]
    finally:
        stop.set()
        thread.join()
    assert [s for s, _ in answers] == [200] * 20, answers
    status, health = answers[-1]
    assert health["ok"] is False and health["robot_link"] in (None, "lost"), health   # no robot here
    status, body = get(st.api_port, "/api/state")          # the control node's own state, never the junk
    assert (status == 200 and body["protocol"] == 1 and "contacts" in body) or status == 503, body


def test_deeply_nested_command_gets_a_clear_error(junk_stack):
    bus = junk_stack.bus
    for depth in (100_000, 2_000, 40):
        payload = b'{"type": "move", "effector": "left_hand", "delta": ' + b"[" * depth + b"]" * depth + b"}"
        r = raw_query(bus, bus.keys.control_command, payload)
        assert r["ok"] is False and r["error"]["kind"] == "invalid", r
        assert "internal error" not in r["error"]["message"] and "Recursion" not in r["error"]["message"], r
    r = raw_query(bus, bus.keys.control_command, b"[" * 100_000)
    assert "nested deeper than 32 levels" in r["error"]["message"], r


@pytest.mark.parametrize("version", [True, 1.0, "1", 2])
def test_protocol_must_be_the_integer_one(junk_stack, version):
    bus = junk_stack.bus
    r = bus.request(bus.keys.control_command, {"type": "controller", "mode": "seiko", "protocol": version},
                    timeout=10)
    assert r["ok"] is False and r["error"]["field"] == "protocol", r
    r = bus.request(bus.keys.recorder_request, {"action": "status", "protocol": version}, timeout=10)
    assert r["ok"] is False and r["error"]["field"] == "protocol", r


@pytest.mark.parametrize("name", ["x\n", 123, "a/b", "", ["x"], "x" * 65])
def test_recorder_refuses_bad_names_naming_the_field(junk_stack, name):
    st = junk_stack
    r = st.bus.request(st.bus.keys.recorder_request, {"action": "start", "name": name}, timeout=20)
    if name == "":                          # empty: the default time-stamped name, as documented
        assert r["ok"], r
        st.bus.request(st.bus.keys.recorder_request, {"action": "stop"}, timeout=20)
        return
    assert r["ok"] is False and r["error"]["field"] == "recording.name" and r["error"]["kind"] == "invalid", r
    assert not any("\n" in p.name for p in st.recordings.iterdir())
