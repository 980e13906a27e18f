"""The Zenoh layer in one process: configurations, a hub and its clients, queries, liveliness."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest
import zenoh
from conftest import RERUN_ONCE

from seiko_teleop.server.bus import (
    DEFAULT_ENDPOINT,
    Bus,
    BusUnavailable,
    Latest,
    make_config,
    query_json,
    serve_queries,
)
from seiko_teleop.server.nodes.harness import STRETCH, Deadline, free_port
from seiko_teleop.server.protocol import ok_reply

pytestmark = [pytest.mark.timeout(60), pytest.mark.live, RERUN_ONCE]
ROOT = Path(__file__).resolve().parents[1]


def test_default_configs_stay_on_loopback_without_scouting():
    client = make_config()
    assert json.loads(client.get_json("mode")) == "client"
    assert json.loads(client.get_json("connect/endpoints")) == [DEFAULT_ENDPOINT] == ["tcp/127.0.0.1:7448"]
    hub = make_config(listen=["tcp/127.0.0.1:7999"])
    assert json.loads(hub.get_json("mode")) == "peer"
    assert json.loads(hub.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7999"]
    for conf in (client, hub):
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
        assert json.loads(conf.get_json("scouting/gossip/enabled")) is False


def test_the_multi_machine_config_is_a_client_of_a_router():
    conf = make_config(config_file=ROOT / "docs" / "zenoh-multi-machine.json5")
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/192.168.1.10:7447"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False


def test_no_hub_is_a_clear_error():
    t0 = time.monotonic()
    with pytest.raises(BusUnavailable, match="no Zenoh hub reachable at tcp/127.0.0.1:"):
        Bus("robot", connect=[f"tcp/127.0.0.1:{free_port()}"], timeout=0.5)
    assert time.monotonic() - t0 < 5.0


def wait_until(what: str, predicate, timeout: float = 10.0):
    """Poll ``predicate`` until true; the deadline grows with the machine's measured stall."""
    deadline = Deadline(timeout)
    while not (value := predicate()):
        assert not deadline.expired(), f"{what} ({deadline})"
        deadline.sleep(0.02)
    return value


def test_clients_of_a_hub_talk_through_it():
    """Each step waits for the event it needs — the hub has routed a subscriber to the publisher
    (matching status), a queryable to the querier, every liveliness token — not for a fixed time."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Bus("bus", "t", listen=[endpoint]) as hub, Bus("robot", "t", connect=[endpoint]) as a, \
            Bus("control", "t", connect=[endpoint]) as b:
        got, frames = Latest(), Latest()
        sub = b.session.declare_subscriber("t/robot/sensors", zenoh.handlers.RingChannel(1))
        counted = b.session.declare_subscriber("t/robot/sensors", lambda s: frames.put(s.payload.to_bytes()))
        seen = b.session.declare_subscriber("t/robot/truth", lambda s: got.put(s.payload.to_bytes()))
        serve_queries(a.session, "t/robot/info", lambda q: ok_reply("info", {"asked": query_json(q)}))
        pub = a.frame_publisher("t/robot/sensors")
        truth = a.json_publisher("t/robot/truth")
        querier = b.session.declare_querier("t/robot/info")
        wait_until("no route from the publisher to the subscribers", lambda: pub.matching_status.matching)
        wait_until("no route to t/robot/truth", lambda: truth.matching_status.matching)
        wait_until("no route from the querier to the queryable", lambda: querier.matching_status.matching)
        for i in range(5):
            pub.put(bytes([i]))
            time.sleep(0.01)
        wait_until("the last frame was not delivered", lambda: frames.peek() == bytes([4]))
        sample = sub.recv()                       # RingChannel(1): the newest only
        assert sample.payload.to_bytes() == bytes([4])
        Bus.put_json(truth, {"x": 1})
        assert json.loads(got.wait_newer(0, 2.0)) == {"x": 1} and got.count == 1
        reply = b.request("t/robot/info", {"q": 2}, timeout=2.0)
        assert reply == {"ok": True, "protocol": 1, "type": "info", "result": {"asked": {"q": 2}}}
        assert b.request("t/nobody", timeout=0.5) is None
        assert wait_until("liveliness tokens missing", lambda: {"bus", "robot", "control"} <= b.alive())
        assert hub.keys.prefix == "t"
        for entity in (seen, counted, querier):
            entity.undeclare()


def test_a_blocked_recv_ends_when_the_session_closes():
    """A thread blocked in ``recv`` gets a ``ZError`` when the session closes, instead of blocking
    forever. Zenoh words it "closed" when the close finds the thread inside ``recv`` and "deleted"
    when the thread reaches ``recv`` after the close (a loaded machine can delay the thread's start
    past any sleep): either way the call ended with the error, which is what the nodes rely on."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = Bus("", "t", listen=[endpoint])
    sub = bus.session.declare_subscriber("t/x", zenoh.handlers.RingChannel(1))
    out = []
    started = threading.Event()

    def wait():
        started.set()
        try:
            sub.recv()
        except zenoh.ZError as exc:
            out.append(str(exc))
    th = threading.Thread(target=wait)
    th.start()
    assert started.wait(10.0 * STRETCH)
    time.sleep(0.2)
    bus.close()
    deadline = Deadline(2.0)
    while th.is_alive() and not deadline.expired():
        deadline.sleep(0.02)
    assert not th.is_alive(), f"recv still blocked after the close ({deadline})"
    assert out and ("closed" in out[0] or "deleted" in out[0]), out


def test_latest_slot_waits_and_times_out():
    slot = Latest()
    assert slot.wait_newer(0, 0.05) is None and slot.age() == float("inf")
    threading.Timer(0.05, slot.put, args=("v",)).start()
    assert slot.wait_newer(0, 2.0) == "v" and slot.count == 1 and slot.age() < 1.0


def test_a_node_is_announced_only_when_it_says_it_serves():
    """``bus_from_args`` opens a node's bus unannounced: its liveliness token, which clients wait for
    before they query it, appears at :meth:`Bus.announce`, after its queryables are declared."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Bus("bus", "t", listen=[endpoint]) as hub, Bus("recorder", "t", connect=[endpoint], announce=False) as node:
        serve_queries(node.session, "t/recorder/request", lambda q: ok_reply("recording", {}))
        time.sleep(0.3)
        assert "recorder" not in hub.alive(timeout=1.0)
        node.announce()
        node.announce()                                   # once
        wait_until("the token did not appear", lambda: "recorder" in hub.alive(timeout=1.0))
        assert hub.request("t/recorder/request", {}, timeout=5.0)["ok"]
