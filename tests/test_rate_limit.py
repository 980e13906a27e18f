"""Issue 15, item 8: a client that floods ``P/control/command`` is refused over its rate, with
``field: rate`` and a message that says so, while another client is still served.

Real Zenoh sessions on loopback (in this process: a listening node session and two client
sessions) and the real control node's command service (:class:`server.nodes.control.ControlNode`,
no robot node: accepted commands answer ``robot_link`` unavailable, which is not a rate refusal).
Before (main at baff095) nothing limited a client: all 400 commands here were handled.
"""

from __future__ import annotations

import time
import uuid

import pytest

from seiko_teleop.server.bus import Bus
from seiko_teleop.server.nodes.control import ControlNode
from seiko_teleop.server.nodes.harness import free_port
from seiko_teleop.server.nodes.rate_limit import COMMAND_BURST, COMMAND_RATE_HZ, ClientRates

pytestmark = pytest.mark.timeout(120)
MOVE = {"type": "move", "effector": "left_hand", "delta": [0.0, 0.0, 0.001]}


def test_token_bucket_counts():
    now = [0.0]
    rates = ClientRates(rate=10.0, burst=5, total=1000.0, clock=lambda: now[0])
    assert [rates.check("a") for _ in range(6)][:5] == [None] * 5
    assert "10 commands/s" in rates.check("a")
    assert rates.check("b") is None                  # another client has its own bucket
    now[0] += 0.1                                     # 0.1 s at 10/s: one more command
    assert rates.check("a") is None and rates.check("a") is not None


def test_a_flooding_client_is_refused_and_another_is_served(robot):
    port, prefix = free_port(), "rate" + uuid.uuid4().hex[:8]
    endpoint = f"tcp/127.0.0.1:{port}"
    node_bus = Bus("control", prefix, listen=[endpoint])
    try:
        ControlNode(node_bus, robot)
        with Bus("", prefix, connect=[endpoint]) as flood, Bus("", prefix, connect=[endpoint]) as other:
            key = node_bus.keys.control_command
            assert flood.request(key, MOVE, timeout=10.0) is not None          # the node answers
            t0 = time.monotonic()
            replies = [flood.request(key, MOVE, timeout=5.0) for _ in range(400)]
            elapsed = time.monotonic() - t0
            fields = [(r or {}).get("error", {}).get("field") for r in replies]
            refused = fields.count("rate")
            allowed = COMMAND_BURST - 1 + COMMAND_RATE_HZ * elapsed             # the bucket's count
            print(f"400 commands in {elapsed:.2f} s: {refused} refused (bucket allows {allowed:.0f})")
            if allowed < 400:
                assert refused >= 400 - allowed - 2, (refused, allowed)
                assert refused > 0
                msg = next(r["error"] for r in replies if r["error"]["field"] == "rate")
                assert msg["kind"] == "refused" and "commands/s from this client" in msg["message"]
            assert fields.count("robot_link") == 400 - refused                 # the others were handled
            r = other.request(key, MOVE, timeout=5.0)
            assert r["error"]["field"] == "robot_link"                          # served, not rate-refused
    finally:
        node_bus.close()


def test_moves_queued_before_a_tick_are_coalesced_to_the_newest(robot):
    """Superseded moves cost the loop nothing: the newest per effector is applied at the tick."""
    from seiko_teleop.server.nodes.commands import parse_command

    port, prefix = free_port(), "coal" + uuid.uuid4().hex[:8]
    node_bus = Bus("control", prefix, listen=[f"tcp/127.0.0.1:{port}"])
    try:
        node = ControlNode(node_bus, robot)
        node.link = "ok"                                 # as after the first sensor frame (no robot node here)
        rt = node.session.retargeter
        start = rt.target_pose("left_hand").translation.copy()
        replies = [node.execute(parse_command({"type": "move", "effector": "left_hand",
                                               "position": list(start + [0.0, 0.0, dz])}))
                   for dz in (0.01, 0.02, 0.03)]
        assert [r["coalesced"] for r in replies] == [False, True, True]
        assert list(node.pending) == ["left_hand"]
        with node.lock:
            node.apply_pending(0.0)
        assert node.pending == {}
        goal = rt.filters["left_hand"].goal.position
        assert goal == pytest.approx(start + [0.0, 0.0, 0.03], abs=1e-12)   # m: the newest, the others dropped
    finally:
        node_bus.close()


def test_expert_commands_can_be_turned_off(robot):
    """``--no-expert`` (seiko run, control, robot): override_force and disturbance refused, naming the type."""
    from seiko_teleop.server.cli import build_parser
    from seiko_teleop.server.nodes.commands import CommandRejected, parse_command

    assert build_parser().parse_args(["run", "--no-expert"]).no_expert
    assert build_parser().parse_args(["control", "--no-expert"]).no_expert
    port, prefix = free_port(), "exp" + uuid.uuid4().hex[:8]
    node_bus = Bus("control", prefix, listen=[f"tcp/127.0.0.1:{port}"])
    try:
        node = ControlNode(node_bus, robot)
        node.link, node.expert = "ok", False
        for obj in ({"type": "override_force", "forces": {"left_foot": [0, 0, 440]}},
                    {"type": "disturbance", "body": "torso", "force": [60, 0, 0], "duration": 0.15}):
            with pytest.raises(CommandRejected) as err:
                node.execute(parse_command(obj))
            assert (err.value.field, err.value.kind) == (obj["type"], "refused")
            assert "expert" in err.value.message
        assert node.execute(parse_command(MOVE))["coalesced"] is False       # other commands still served
    finally:
        node_bus.close()
