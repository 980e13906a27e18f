"""The typed bus messages (server.messages): docs/protocol.md's keys against the models both ways,
and real messages of the robot and control nodes (real MuJoCo, real Zenoh) parsed by them."""

from __future__ import annotations

import json
import re
import socket
import threading
import time
import typing
from pathlib import Path

import pytest
from pydantic import BaseModel

from seiko_teleop.server.messages import (
    ControlEvent,
    ControlInfo,
    ControlState,
    RecorderStatus,
    Reply,
    RobotDescription,
    SessionMessage,
    WorldMessage,
)

DOC = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text(encoding="utf-8")


def _section(heading: str) -> str:
    start = DOC.index(heading)
    nxt = DOC.find("\n#", start + len(heading))
    return DOC[start:nxt if nxt > 0 else None]


def _json_block(heading: str) -> list[dict]:
    """The JSON objects of the first ```json block under ``heading`` (one object, or one per line)."""
    sec = _section(heading)
    block = sec[sec.index("```json") + 7:sec.index("```", sec.index("```json") + 7)].strip()
    out, i, decoder = [], 0, json.JSONDecoder()
    while i < len(block):
        obj, i = decoder.raw_decode(block, i)
        out.append(obj)
        while i < len(block) and block[i].isspace():
            i += 1
    return out


def _table_names(key: str) -> set[str]:
    """The quoted key names in the payload cell of the Keys table row of ``key``."""
    row = next(line for line in DOC.splitlines() if line.startswith(f"| `{key}` |"))
    payload = row.split("|")[5]
    return set(re.findall(r'"([a-z_]+)"', payload))


def _nested(model: type[BaseModel], name: str):
    """(model, container) of a field holding messages: container ``None``, ``"dict"`` or ``"list"``."""
    ann = model.model_fields[name].annotation
    stack = [(ann, None)]
    while stack:
        tp, container = stack.pop()
        origin = typing.get_origin(tp)
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            return tp, container
        args = typing.get_args(tp)
        if origin is dict:
            stack.append((args[1], "dict"))
        elif origin is list:
            stack.append((args[0], "list"))
        else:
            stack += [(a, container) for a in args]
    return None, None


def _compare(model: type[BaseModel], examples: list[dict], where: str, problems: list[str]) -> None:
    shown = set().union(*(e.keys() for e in examples))
    fields = set(model.model_fields)
    problems += [f"{where}.{k}: in the docs, not in {model.__name__}" for k in sorted(shown - fields)]
    problems += [f"{where}.{k}: in {model.__name__}, not in the docs" for k in sorted(fields - shown)]
    for name in sorted(shown & fields):
        sub, container = _nested(model, name)
        if sub is None:
            continue
        values = [e[name] for e in examples if e.get(name) is not None]
        if container == "dict":
            values = [v for d in values for v in d.values()]
        elif container == "list":
            values = [v for lst in values for v in lst]
        values = [v for v in values if isinstance(v, dict)]
        if values:
            _compare(sub, values, f"{where}.{name}", problems)


def test_every_key_of_the_docs_is_in_the_models_and_back():
    problems: list[str] = []
    _compare(RobotDescription, _json_block("### `P/robot/info`"), "P/robot/info", problems)
    _compare(Reply, _json_block("## Teleop commands (`P/control/command`)"), "reply", problems)
    _compare(ControlState, _json_block("## Control state (`P/control/state`)"), "P/control/state", problems)
    _compare(SessionMessage, _json_block("**The session stream.**"), "P/control/session", problems)
    for key, model in (("P/control/events", ControlEvent), ("P/recorder/status", RecorderStatus),
                       ("P/robot/world", WorldMessage), ("P/control/info", ControlInfo)):
        names, fields = _table_names(key), set(model.model_fields)
        assert names, key
        problems += [f"{key}.{k}: in the docs, not in {model.__name__}" for k in sorted(names - fields)]
        problems += [f"{key}.{k}: in {model.__name__}, not in the docs" for k in sorted(fields - names)]
    assert not problems, "\n".join(problems)


def test_the_models_refuse_an_unknown_key_naming_it():
    with pytest.raises(ValueError, match="colour"):
        ControlEvent.model_validate({"protocol": 1, "time": 0.0, "level": "INFO", "text": "x", "colour": "red"})
    with pytest.raises(ValueError, match="kind"):
        Reply.model_validate({"ok": False, "protocol": 1, "type": "push",
                              "error": {"field": "push", "message": "m", "kind": "bad"}})


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.live
@pytest.mark.timeout(180)
def test_real_node_messages_parse_with_the_models(robot):
    """A robot node (MuJoCo, paced) and a control node on a Zenoh hub: the state once the link is ok,
    the robot description and world, an accepted and a refused command's replies and the events."""
    import numpy as np

    from seiko_teleop.server.bus import Bus
    from seiko_teleop.server.descriptions import mesh_files
    from seiko_teleop.server.nodes.commands import LIVE_MODES
    from seiko_teleop.server.nodes.control import ControlNode
    from seiko_teleop.server.nodes.robot import RobotNode
    from seiko_teleop.server.scenario import load_scenario

    endpoint, prefix = f"tcp/127.0.0.1:{_free_port()}", f"msg_{_free_port()}"
    scn = load_scenario("hand_support_disturbance")
    with Bus("bus", prefix, listen=[endpoint]), Bus("robot", prefix, connect=[endpoint]) as rbus, \
            Bus("control", prefix, connect=[endpoint]) as cbus, Bus("", prefix, connect=[endpoint]) as bus:
        events: list[dict] = []
        stream: list[dict] = []
        sub = bus.session.declare_subscriber(bus.keys.control_events,
                                             lambda s: events.append(json.loads(s.payload.to_bytes())))
        sub_session = bus.session.declare_subscriber(bus.keys.control_session,
                                                     lambda s: stream.append(json.loads(s.payload.to_bytes())))
        nodes = [RobotNode(rbus, robot, scn), ControlNode(cbus, robot, scenario=scn)]
        stops = [threading.Event() for _ in nodes]
        threads = [threading.Thread(target=n.run, args=(e,), daemon=True) for n, e in zip(nodes, stops, strict=True)]
        for th in threads:
            th.start()
        try:
            deadline, state = time.monotonic() + 60, None
            while time.monotonic() < deadline:
                state = nodes[1].state()
                if state["robot_link"] == "ok" and state["joints_measured"] is not None:
                    break
                time.sleep(0.1)
            assert state is not None and state["robot_link"] == "ok", state and state["robot_link_reason"]
            parsed = ControlState.model_validate(state)
            assert set(parsed.contacts) == set(robot.effectors) and parsed.solver.ticks > 0
            info = RobotDescription.model_validate(bus.request(bus.keys.robot_info, {}, timeout=10.0))
            assert info.joint_names == list(robot.joint_names) and info.sensor_layout.sensor_bytes == 992
            world = WorldMessage.model_validate(bus.request(bus.keys.robot_world, {}, timeout=10.0))
            assert len(world.world) == len(scn.world) == len(world.shapes)
            for obj, shape in zip(scn.world, world.shapes, strict=True):     # a wall's box lies behind its face
                if obj.type == "wall":
                    n = np.asarray(obj.normal, float) / np.linalg.norm(obj.normal)
                    assert np.allclose(shape.position, np.asarray(obj.position) - 0.5 * obj.thickness * n, atol=1e-12)
            control = ControlInfo.model_validate(bus.request(bus.keys.control_info, {}, timeout=10.0))
            assert control.modes == list(LIVE_MODES) and "hand_support_disturbance" in control.scenarios
            uri = info.model.meshes[0]
            got = [r.ok.payload.to_bytes() for r in bus.session.get(bus.keys.robot_mesh, payload=json.dumps(
                {"uri": uri}), timeout=10.0) if r.ok is not None]
            assert got == [mesh_files(robot)[uri].read_bytes()]
            refused = bus.request(bus.keys.robot_mesh, {"uri": "file:///etc/passwd"}, timeout=10.0)
            assert refused["error"]["field"] == "uri" and refused["error"]["kind"] == "not_found"
            ok = Reply.model_validate(bus.request(bus.keys.control_command, {
                "type": "move", "effector": "left_hand", "delta": [0.0, 0.0, 0.01]}, timeout=10.0))
            assert ok.ok and ok.error is None and "control_time" in ok.result
            bad = Reply.model_validate(bus.request(bus.keys.control_command, {
                "type": "push", "effector": "left_hand", "normal_force": 30.0}, timeout=10.0))
            assert not bad.ok and bad.error.field == "push.effector" and bad.error.kind == "refused"
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and not any("command: move" in e.get("text", "") for e in events):
                time.sleep(0.05)
            assert any("command: move" in e["text"] for e in events), events
            for e in list(events):
                ControlEvent.model_validate(e)
            while time.monotonic() < deadline + 5 and not any(m.get("kind") == "command" for m in stream):
                time.sleep(0.05)
            (move,) = [SessionMessage.model_validate(m) for m in stream if m.get("kind") == "command"]
            assert move.seq == 1 and move.event == {"move": {"effector": "left_hand", "delta": [0.0, 0.0, 0.01]}}
            assert move.session == nodes[1].session_id and move.at >= 0.0
            log = bus.request(bus.keys.control_session_log, {"session": move.session, "from": 0, "to": 0}, timeout=10.0)
            start = SessionMessage.model_validate(log["result"]["messages"][0])
            assert start.kind == "start" and start.scenario.startswith("name: hand_support_disturbance")
            assert ControlState.model_validate(nodes[1].state()).session_seq == 1
        finally:
            sub_session.undeclare()
            sub.undeclare()
            for e in stops:
                e.set()
            for th in threads:
                th.join(10.0)
