"""The live command log stays small (issue 15, item 9): the control node keeps every accepted operator
command for replay (:class:`server.session.ControlSession`), as compact JSON, not as the pydantic
objects that held the parsed command (≈ 1.3 kB per move, measured with tracemalloc), and no more
than ``MAX_LOGGED`` of them (the rest counted in ``commands_dropped``)."""

from __future__ import annotations

import gc
import tracemalloc

import pytest

import seiko_teleop.server.session as session_module
from seiko_teleop.server.nodes.commands import parse_command
from seiko_teleop.server.runner import initial_posture
from seiko_teleop.server.scenario import Scenario
from seiko_teleop.server.session import ControlSession

BYTES_PER_COMMAND = 400      # B retained per logged move; the pydantic Events kept ≈ 1344 B


def _session(robot) -> ControlSession:
    scn = Scenario(name="live", duration=1e9, controller="kinematic")
    s = ControlSession(robot, "kinematic", scn, physics=False)
    s.reset(initial_posture(robot, scn))
    return s


def _moves(n: int) -> list:
    return [parse_command({"type": "move", "effector": "left_hand", "delta": [0.0, 0.0, 0.01 * (-1) ** i]})
            for i in range(n)]


def test_logged_moves_cost_under_400_bytes_each_and_replay_equal(robot):
    s = _session(robot)
    n = 1000
    cmds = _moves(n)
    for cmd in cmds[:10]:                 # warm caches (pydantic serialisers, the retargeter's first move)
        s.command(cmd, 0.0)
    s.step(None, 0.0)
    gc.collect()
    tracemalloc.start(1)
    try:
        before = tracemalloc.get_traced_memory()[0]
        for cmd in cmds[10:]:
            s.command(cmd, 0.0)
        s.step(None, robot.dt)           # stamps every command with this tick's pipeline time
        del cmd
        gc.collect()
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert s.commands_logged == n and s.commands_dropped == 0
    per_command = grown / (n - 10)
    assert per_command < BYTES_PER_COMMAND, f"{per_command:.0f} B retained per logged move"
    log = s.command_log
    assert [e.at for e in log[:10]] == [0.0] * 10 and {e.at for e in log[10:]} == {round(robot.dt, 6)}
    assert [e.move.delta for e in log] == [c.delta for c in cmds]
    assert all(e.move.speed == c.speed and e.move.effector == "left_hand" for e, c in zip(log, cmds, strict=True))
    scn = s.as_scenario("replay", 1.0)
    assert [e.move.delta for e in scn.events] == [c.delta for c in cmds]


def test_the_log_is_bounded_and_counts_what_it_drops(robot, monkeypatch):
    monkeypatch.setattr(session_module, "MAX_LOGGED", 100)
    s = _session(robot)
    for cmd in _moves(150):
        s.command(cmd, 0.0)
    s.step(None, 0.0)
    assert (s.commands_logged, s.commands_dropped) == (100, 50)
    s.reset(initial_posture(robot, s.scenario))
    assert (s.commands_logged, s.commands_dropped) == (0, 0)


@pytest.mark.parametrize("obj", [
    {"type": "velocity", "effector": "left_hand", "linear": [0.0, 0.0, 0.02], "duration": 0.5},
    {"type": "move", "effector": "right_hand", "position": [0.3, -0.3, 1.0], "orientation": [0.0, 0.0, 0.0, 1.0],
     "speed": 0.1},
])
def test_logged_commands_come_back_equal(robot, obj):
    s = _session(robot)
    cmd = parse_command(obj)
    s.log_command(cmd)
    s.step(None, 0.0)
    (event,) = s.command_log
    action = getattr(event, cmd.type)
    for key, value in obj.items():
        if key != "type":
            assert tuple(getattr(action, key)) == tuple(value) if isinstance(value, list) else \
                getattr(action, key) == value, key


def _stream(s: ControlSession, epoch: int = 7, session: int = 11) -> list[bytes]:
    """The P/control/session messages the control node publishes for this session (server.session_stream)."""
    from seiko_teleop.server.session_stream import command_message, start_message
    out = [start_message(epoch, session, 0.5, s.start_mode, s.scenario)]
    s.on_stamp = lambda seq, at, raw: out.append(command_message(epoch, session, seq, at, raw))
    return out


def _commands(robot, s: ControlSession) -> None:
    """Five accepted commands over 4 ticks (two in one tick), kinematic."""
    objs = [{"type": "move", "effector": "left_hand", "delta": [0.0, 0.0, 0.02]},
            {"type": "velocity", "effector": "right_hand", "linear": [0.0, 0.0, 0.01], "duration": 0.5},
            {"type": "move", "effector": "right_hand", "position": [0.3, -0.3, 1.0], "speed": 0.1},
            {"type": "override_force", "forces": {}},
            {"type": "move", "effector": "left_hand", "delta": [0.0, 0.0, -0.02]}]
    for k, obj in enumerate(objs):
        s.command(parse_command(obj), s.pipeline_time)
        if k != 2:
            s.step(None, s.pipeline_time)


def test_the_stream_rebuilds_the_control_nodes_own_session_scenario(robot):
    """The recorder's scenario from the P/control/session messages (SessionLog) equals the control
    node's own log's (ControlSession.as_scenario): same events, same times (both exact: one stamp)."""
    import json

    from seiko_teleop.server.messages import SessionMessage
    from seiko_teleop.server.scenario import RobotInfo
    from seiko_teleop.server.session_stream import SessionLog
    s = _session(robot)
    stream = _stream(s)
    _commands(robot, s)
    log = SessionLog(7, 11)
    for raw in stream:
        assert log.add(SessionMessage.model_validate(json.loads(raw))) == []
    duration = s.pipeline_time
    mine = log.scenario("x", duration, RobotInfo.from_robot(robot))
    ref = s.as_scenario("x", duration)
    assert [e.kind for e in mine.events] == [e.kind for e in ref.events] and len(ref.events) == 5
    assert [e.at for e in mine.events] == [e.at for e in ref.events]
    assert [e.model_dump() for e in mine.events] == [e.model_dump() for e in ref.events]
    assert (mine.duration, mine.controller, mine.initial) == (ref.duration, ref.controller, ref.initial)
    assert log.missing() == [] and "INCOMPLETE" not in mine.description


def test_a_lost_message_is_a_reported_gap_and_the_rest_still_loads(robot):
    """Seq 3 lost (and no control node to ask again): missing() names it, the YAML holds the other
    commands at their times and says INCOMPLETE in its description; a lost last message is a gap
    once a state announces its seq; a lost start message leaves no scenario."""
    import json

    from seiko_teleop.server.messages import SessionMessage
    from seiko_teleop.server.scenario import RobotInfo, ScenarioError, parse_yaml
    from seiko_teleop.server.session_stream import SessionLog
    s = _session(robot)
    stream = _stream(s)
    _commands(robot, s)
    msgs = [SessionMessage.model_validate(json.loads(raw)) for raw in stream]
    log = SessionLog(7, 11)
    gaps = [log.add(m) for m in msgs if m.seq not in (3, 5)]
    assert gaps == [[], [], [], [[3, 3]]]
    log.announce(5)                                    # P/control/state: session_seq 5
    assert log.missing() == [[3, 3], [5, 5]]
    scn = log.scenario("x", s.pipeline_time, RobotInfo.from_robot(robot))
    assert [e.at for e in scn.events] == [m.at for m in msgs if m.seq in (1, 2, 4)]
    assert "INCOMPLETE: 2 operator commands missing (seq 3, 5)" in scn.description
    assert parse_yaml(scn.to_yaml(), RobotInfo.from_robot(robot)).events == scn.events
    headless = SessionLog(7, 11)
    for m in msgs[1:]:
        headless.add(m)
    assert headless.missing() == [[0, 0]]
    with pytest.raises(ScenarioError, match="start message"):
        headless.scenario("x", 1.0)
