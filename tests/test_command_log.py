"""The live command log stays small (issue 15, item 9): the control node keeps every accepted operator
command for replay (:class:`server.session.ControlSession`), as compact JSON, not as the pydantic
objects that held the parsed command (≈ 1.3 kB per move, measured with tracemalloc), and no more
than ``MAX_LOGGED`` of them (the rest counted in ``commands_dropped``)."""

from __future__ import annotations

import gc
import tracemalloc

import pytest

import server.session as session_module
from server.nodes.commands import parse_command
from server.runner import initial_posture
from server.scenario import Scenario
from server.session import ControlSession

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
