"""The live service as real processes on loopback: robot, control, recorder and API nodes on a hub.

Each test asserts numbers or named errors. The weight seen by the two ankle sensors is the robot's
weight minus the two feet below them: 9.81 × (90.272 − 2 × 1.605) = 854.09 N (sim/README.md).
The tests that only read and command use the session's shared stack (``tests/conftest.py``); those
that kill or restart nodes, or reset to another scenario, come last, on ``own_stack``.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time
import urllib.request

import numpy as np
import pytest
import zenoh
from conftest import FEET, RERUN_ONCE, WEIGHT_ABOVE_SENSORS, feet_force, rerun_cli, settled, standing
from test_recording import column

from seiko_teleop.server.bus import Bus
from seiko_teleop.server.protocol import rerun_urls

pytestmark = [pytest.mark.timeout(300), pytest.mark.live, RERUN_ONCE]


class Collector:
    """Every sample of some keys, decoded later (the callback only copies)."""

    def __init__(self, bus, *keys):
        self.samples: dict[str, list] = {k: [] for k in keys}
        self._subs = [bus.session.declare_subscriber(k, lambda s, k=k: self.samples[k].append(
            (time.monotonic(), s.payload.to_bytes()))) for k in keys]

    def json(self, key: str) -> list[dict]:
        return [json.loads(raw) for _, raw in self.samples[key]]

    def close(self):
        for s in self._subs:
            s.undeclare()


def collect(bus, seconds: float, *keys) -> Collector:
    c = Collector(bus, *keys)
    time.sleep(seconds)
    c.close()
    return c


def assert_standing(states: list[dict], truth: list[dict], seconds: float) -> None:
    """Both feet enabled and carrying the weight within 2 % in every state, the base height within
    1 cm, no fall; at least 25 Hz of states (50 Hz nominal: the shared machine stalls) and the robot
    link up in ≥ 80 % of them (a stall > 50 ms is reported as a loss, as it should be)."""
    assert len(states) >= 25 * seconds, f"{len(states)} states in {seconds} s"
    assert len(truth) >= 20 * seconds, f"{len(truth)} truth messages in {seconds} s"
    forces = np.array([feet_force(s) for s in states])
    assert all(s["contacts"][n]["enabled"] and s["contacts"][n]["phase"] == "enabled" for s in states for n in FEET)
    assert np.all(np.abs(forces - WEIGHT_ABOVE_SENSORS) < 0.02 * WEIGHT_ABOVE_SENSORS), \
        f"feet force {forces.min():.1f}..{forces.max():.1f} N vs {WEIGHT_ABOVE_SENSORS} N"
    z = np.array([t["base_position"][2] for t in truth])
    assert z.max() - z.min() < 0.01, f"base height range {1e3 * (z.max() - z.min()):.1f} mm"
    assert not any(t["fell"] for t in truth)
    ok = np.mean([s["robot_link"] == "ok" for s in states])
    assert ok >= 0.8, f"robot link ok in {100 * ok:.0f} % of the states"


class Starvation:
    """How long each node's most-starved thread waited, runnable, for a CPU during a window
    (LocalStack.cpu_waits). ``stop()`` ends the window; in ``with starvation.explains():`` a failed
    assertion is re-raised as "the machine stalled" when some node's thread waited over a third of
    the window (the nodes were not given the CPU, whatever they were asked to do); otherwise, and
    when the assertions hold, nothing changes."""

    def __init__(self, stack, *nodes: str):
        self.stack, self.nodes = stack, nodes
        self.t0, self.wait0 = time.monotonic(), {n: stack.cpu_waits(n) for n in nodes}
        self.window, self.waited = None, {}

    def stop(self) -> None:
        self.window = time.monotonic() - self.t0
        for n in self.nodes:
            now = self.stack.cpu_waits(n)
            self.waited[n] = round(max((w - self.wait0[n].get(tid, 0.0) for tid, w in now.items()), default=0.0), 2)

    @contextlib.contextmanager
    def explains(self):
        try:
            yield
        except AssertionError as exc:
            starved = {n: w for n, w in self.waited.items() if w > self.window / 3}
            if starved:
                raise AssertionError(f"the machine stalled: in {self.window:.1f} s a thread of these nodes waited "
                                     f"that many seconds for a CPU: {starved}; load average {os.getloadavg()}; "
                                     f"the check that failed: {exc}") from exc
            raise


def client(stack):
    """A bus client of ``stack``, once the robot stands settled and every node is alive."""
    with stack.client() as b:
        stack.wait_state(b, settled, timeout=60)
        stack.wait_alive(b, "robot", "control", "recorder", "api")
        yield b


@pytest.fixture(scope="module")
def stack(shared_stack):
    return shared_stack


@pytest.fixture(scope="module")
def bus(stack):
    yield from client(stack)


@pytest.fixture(scope="module")
def own_bus(own_stack):
    yield from client(own_stack)


def plain_command(endpoint: str, prefix: str, payload: bytes, timeout: float = 5.0) -> dict:
    """Send one JSON command with nothing but ``zenoh.open`` (what any client would do)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as session:
        replies = list(session.get(f"{prefix}/control/command", payload=payload, timeout=timeout))
    assert len(replies) == 1, f"expected one reply, got {len(replies)}"
    return json.loads(replies[0].ok.payload.to_bytes())


def command(bus, obj: dict) -> dict:
    reply = bus.request(bus.keys.control_command, obj, timeout=5.0)
    assert reply is not None, "the control node did not answer"
    return reply


def test_standing_steady_state_for_10_s(stack, bus):
    starvation = Starvation(stack, "robot", "control", "bus")
    c = collect(bus, 10.0, bus.keys.control_state, bus.keys.robot_truth)
    starvation.stop()
    states, truth = c.json(bus.keys.control_state), c.json(bus.keys.robot_truth)
    with starvation.explains():
        assert_standing(states, truth, 10.0)
        assert states[-1]["solver"]["controller"] == "solved" and states[-1]["mode"] == "seiko"
        assert states[-1]["solver"]["tick_hz"] > 100, states[-1]["solver"]


def test_no_process_of_the_test_stack_runs_real_time(stack):
    """The shared stack starts every node with ``--realtime off`` (SCHED_FIFO nodes would starve
    everything else on 2 cores): each process runs SCHED_OTHER at nice 0 or above."""
    for name, proc in stack.procs.items():
        assert proc.poll() is None, name
        assert os.sched_getscheduler(proc.pid) == os.SCHED_OTHER, name
        assert os.getpriority(os.PRIO_PROCESS, proc.pid) >= 0, name


def test_plain_zenoh_command_moves_the_retargeted_target(stack, bus):
    before = stack.wait_state(bus)["effectors"]["left_hand"]["desired"]
    delta = [0.05, 0.0, 0.04]
    reply = plain_command(stack.endpoint, stack.prefix, json.dumps(
        {"type": "move", "effector": "left_hand", "delta": delta, "speed": 0.05}).encode())
    assert reply["ok"] is True and reply["type"] == "move" and reply["protocol"] == 1
    goal = np.add(before, delta)
    state = stack.wait_state(bus, lambda s: np.linalg.norm(np.subtract(s["effectors"]["left_hand"]["desired"], goal))
                             < 0.01, timeout=8.0)
    moved = np.subtract(state["effectors"]["left_hand"]["desired"], before)
    assert np.allclose(moved, delta, atol=0.01), moved
    assert abs(feet_force(state) - WEIGHT_ABOVE_SENSORS) < 0.02 * WEIGHT_ABOVE_SENSORS, feet_force(state)
    back = command(bus, {"type": "move", "effector": "left_hand", "delta": [-d for d in delta], "speed": 0.1})
    assert back["ok"]


def test_refusals_name_the_field(stack, bus):
    r = command(bus, {"type": "push", "effector": "left_hand", "normal_force": 30.0})
    assert not r["ok"] and r["error"]["field"] == "push.effector" and r["error"]["kind"] == "refused"
    assert "not an enabled contact" in r["error"]["message"]
    r = plain_command(stack.endpoint, stack.prefix, b'{"type": "move", "effector": "left_hand", "delta": [0, NaN, 0]}')
    assert not r["ok"] and r["error"]["field"] == "move.delta[1]" and "finite" in r["error"]["message"]
    r = command(bus, {"type": "push", "effector": "left_foot", "normal_force": 5000.0})
    assert r["error"] == {"field": "push.normal_force", "kind": "invalid",
                          "message": "5000.0 N is outside left_foot's bounds [100.0, 1000.0] N"}
    r = command(bus, {"type": "contact", "effector": "left_foot", "enabled": True, "extra": 1})
    assert r["error"]["field"] == "contact.extra" and r["error"]["message"] == "unknown key"
    r = command(bus, {"type": "warp"})
    assert r["error"]["field"] == "type"
    r = command(bus, {"type": "disturbance", "body": "tail", "force": [1, 0, 0], "duration": 0.1})
    assert r["error"]["field"] == "disturbance.body" and "tail" in r["error"]["message"]
    r = command(bus, {"type": "move", "effector": "left_hand", "delta": [0, 0, 0.01], "protocol": 2})
    assert r["error"]["field"] == "protocol"


def test_disturbance_is_applied_by_the_robot_and_it_stays_up(stack, bus):
    r = command(bus, {"type": "disturbance", "body": "torso", "force": [40.0, 0.0, 0.0], "duration": 0.2})
    assert r["ok"] and r["result"]["body"] == "torso"
    c = collect(bus, 3.0, bus.keys.robot_truth)
    assert not any(t["fell"] for t in c.json(bus.keys.robot_truth))
    assert standing(stack.wait_state(bus, standing, timeout=5.0))


def test_recording_start_stop_writes_the_runner_entities(stack, bus):
    r = command(bus, {"type": "recording", "action": "start", "name": "live_test"})
    assert r["ok"], r
    state = stack.wait_state(bus, lambda s: s["recording"] and s["recording"].get("name") == "live_test", 5.0)
    assert state["recording"]["recording"] is True
    time.sleep(2.0)
    again = command(bus, {"type": "recording", "action": "start", "name": "other"})
    assert again["error"]["kind"] == "refused" and again["error"]["field"] == "recording.action"
    r = command(bus, {"type": "recording", "action": "stop"})
    assert r["ok"] and r["result"]["samples"] >= 80 and r["result"]["bytes"] > 10_000, r
    path = stack.recordings / "live_test.rrd"
    from seiko_teleop.server.recording import RecordingReader
    with RecordingReader(path) as rec:
        cols = set(rec.columns())
    for entity in ("/contacts/left_foot/force/desired", "/contacts/left_foot/force/measured",
                   "/effectors/left_hand/position/target", "/robot/base/position", "/contacts/right_foot/enabled"):
        assert f"{entity}:Scalars:scalars" in cols, entity


def test_rerun_serve_streams_the_live_state_to_a_grpc_client_and_serves_the_viewer(stack, bus):
    """``seiko recorder --rerun-serve``: the bundled web viewer's page, and a real gRPC client (``rerun
    download``) receiving the runner's entity paths with the live numbers (the feet carry the weight)."""
    grpc, viewer = rerun_urls(stack.rerun_grpc_port, stack.rerun_web_port)
    with urllib.request.urlopen(viewer, timeout=10) as page:
        assert page.status == 200 and b"Rerun" in page.read()
    out = stack.log_dir / "rerun_download"
    client = subprocess.Popen([rerun_cli(), "download", "-o", str(out), grpc], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        now = stack.wait_state(bus, standing, timeout=10)["time"]
        time.sleep(2.0)                          # 2 s more of the live state, flushed every 0.2 s
    finally:
        client.terminate()
        client.wait(10)
    from seiko_teleop.server.recording import RecordingReader
    with RecordingReader(out / "output.rrd") as rec:
        entities, df = rec.entities(), rec.dataframe()
    assert {"/contacts/left_foot/force/desired", "/contacts/left_foot/force/measured", "/contacts/right_foot/enabled",
            "/effectors/left_hand/position/target", "/robot/base/position", "/robot/base/truth",
            "/timing/tick_ms"} <= entities
    t, left = column(df, "/contacts/left_foot/force/measured")
    t_right, right = column(df, "/contacts/right_foot/force/measured")
    assert t[-1] >= now and np.sum(t > t[-1] - 1.0) >= 25      # live: up to now, ≥ 25 Hz over the last second
    assert t_right[-1] == t[-1] and abs(left[-1, 2] + right[-1, 2] - WEIGHT_ABOVE_SENSORS) \
        < 0.02 * WEIGHT_ABOVE_SENSORS, (left[-1], right[-1])


def test_nodes_built_with_a_scenario_start_at_its_initial_posture(robot, stack):
    """``seiko robot|control --scenario``: the simulation and the control pipeline (before the first
    frame) start at ``server.runner.initial_posture`` (the runner's start), not the default posture."""
    from seiko_teleop.server.nodes.control import ControlNode
    from seiko_teleop.server.nodes.robot import make_simulation
    from seiko_teleop.server.runner import initial_posture
    from seiko_teleop.server.scenario import load_scenario

    scn = load_scenario("hand_support_disturbance")
    q0 = initial_posture(robot, scn)
    arm = [robot.joint_names.index(n) for n in scn.initial.joints]
    assert np.abs(q0[7:][arm] - robot.q_default[7:][arm]).max() > 0.4      # the scenario moves the right arm
    assert np.allclose(make_simulation(robot, scn).q_pinocchio(), q0, atol=1e-9)
    assert np.allclose(make_simulation(robot).q_pinocchio(), robot.q_default, atol=1e-9)
    with Bus("control", f"{stack.prefix}_posture", connect=[stack.endpoint]) as private:   # no other node there
        state = ControlNode(private, robot, scenario=scn).state()
    assert np.allclose(state["q_desired"], q0, atol=1e-9) and np.allclose(state["joint_command"], q0[7:], atol=1e-9)
    assert state["scenario"] == "hand_support_disturbance" and state["robot_link"] == "lost"
    assert [n for n, c in state["contacts"].items() if c["enabled"]] == list(FEET)


def test_killing_the_api_leaves_the_robot_standing(own_stack, own_bus):
    own_stack.wait_alive(own_bus, "api", timeout=10)         # its token is seen (a 1 s liveliness query can miss it)
    own_stack.stop("api", signal.SIGKILL)
    starvation = Starvation(own_stack, "robot", "control", "bus")
    c = collect(own_bus, 3.0, own_bus.keys.control_state, own_bus.keys.robot_truth)
    starvation.stop()
    with starvation.explains():
        assert_standing(c.json(own_bus.keys.control_state), c.json(own_bus.keys.robot_truth), 3.0)
    assert "api" not in own_bus.alive()


def test_control_loss_makes_the_robot_hold_and_a_new_control_node_takes_over(own_stack, own_bus):
    own_stack.stop("control", signal.SIGKILL)
    c = collect(own_bus, 1.5, own_bus.keys.robot_status, own_bus.keys.robot_truth)
    status = c.json(own_bus.keys.robot_status)
    assert status and status[-1]["state"] == "holding" and status[-1]["command_age_s"] > 0.05
    z = [t["base_position"][2] for t in c.json(own_bus.keys.robot_truth)]
    assert max(z) - min(z) < 0.01 and not c.json(own_bus.keys.robot_truth)[-1]["fell"]
    own_stack.start("control")
    t_start = time.monotonic()
    state = own_stack.wait_state(own_bus, lambda s: standing(s) and s["robot_state"] == "running", timeout=60)
    assert state["solver"]["controller"] == "solved" and time.monotonic() - t_start < 60


def test_robot_loss_stops_commanding_and_a_restart_recovers(own_stack, own_bus):
    # the events' subscriber first: a state received through a subscriber declared after it shows the
    # hub routes it (the "robot link lost" event comes ≈ 60 ms after the kill, a young one could miss it)
    events = Collector(own_bus, own_bus.keys.control_events)
    epoch = own_stack.wait_state(own_bus, standing)["epoch"]
    # this stack's command rate before the loss, on this machine (nominally 500 Hz; a slow 2-core
    # machine running the whole stack measured 152 Hz)
    before = len(collect(own_bus, 3.0, own_bus.keys.robot_commands).samples[own_bus.keys.robot_commands])
    own_stack.stop("robot", signal.SIGKILL)
    t_kill = time.monotonic()
    lost = own_stack.wait_state(own_bus, lambda s: s["robot_link"] == "lost", timeout=2.0)
    assert time.monotonic() - t_kill < 0.5, "link loss reported late"
    assert "no sensor frame" in lost["robot_link_reason"]
    quiet = collect(own_bus, 1.0, own_bus.keys.robot_commands, own_bus.keys.control_state)
    assert quiet.samples[own_bus.keys.robot_commands] == [], "commands published with no robot"
    assert {s["robot_link"] for s in quiet.json(own_bus.keys.control_state)} == {"lost"}
    r = command(own_bus, {"type": "move", "effector": "left_hand", "delta": [0, 0, 0.01]})
    assert r["error"]["field"] == "robot_link" and r["error"]["kind"] == "unavailable"
    texts = [e["text"] for e in events.json(own_bus.keys.control_events)]
    assert any(t.startswith("robot link lost") for t in texts), texts
    own_stack.start("robot")
    state = own_stack.wait_state(own_bus, lambda s: s["epoch"] != epoch and settled(s), timeout=60)
    assert state["robot_link"] == "ok"
    starvation = Starvation(own_stack, "robot", "control", "bus")
    c = collect(own_bus, 3.0, own_bus.keys.control_state, own_bus.keys.robot_truth, own_bus.keys.robot_commands)
    starvation.stop()
    with starvation.explains():
        assert_standing(c.json(own_bus.keys.control_state), c.json(own_bus.keys.robot_truth), 3.0)
        # commanding again at the rate of before the loss (measured: 0.84 of it over the first 3 s after
        # the restart settled, 90 commands in its first second then 115-155 a second, against 152)
        after = len(c.samples[own_bus.keys.robot_commands])
        assert before > 150 and after > 0.6 * before, (before, after)
    events.close()
    texts = [e["text"] for e in events.json(own_bus.keys.control_events)]
    assert any("robot link ok" in t for t in texts) and any("(re)initialised" in t for t in texts)


def test_reset_with_a_scenario_restarts_robot_and_control(own_stack, own_bus):
    epoch = own_stack.wait_state(own_bus)["epoch"]
    r = command(own_bus, {"type": "reset", "scenario": "hand_push"})
    assert r["ok"] and r["result"]["scenario"] == "hand_push", r
    state = own_stack.wait_state(own_bus, lambda s: s["epoch"] != epoch and s["scenario"] == "hand_push"
                                 and settled(s), timeout=30)
    assert state["control_time"] < 5.0 and state["mode"] == "seiko"
    world = own_bus.request(own_bus.keys.robot_world)
    assert world["world"][0]["type"] == "wall"
    r = command(own_bus, {"type": "reset", "scenario": "no_such"})
    assert r["error"]["field"] == "reset.scenario" and r["error"]["kind"] == "not_found"


def test_reset_to_a_scenario_starts_the_robot_at_its_initial_posture(robot, own_stack, own_bus):
    """The robot node's simulation after ``reset`` (as after ``seiko run --scenario``) stands at the
    scenario's ``initial.joints``: measured before its first move (0.5 s), within the servos' sag."""
    from seiko_teleop.server.runner import initial_posture
    from seiko_teleop.server.scenario import load_scenario

    q0 = initial_posture(robot, load_scenario("hand_support_disturbance"))[7:]
    epoch = own_stack.wait_state(own_bus)["epoch"]
    states = Collector(own_bus, own_bus.keys.control_state)
    r = command(own_bus, {"type": "reset", "scenario": "hand_support_disturbance"})
    assert r["ok"], r
    own_stack.wait_state(own_bus, lambda s: s["epoch"] != epoch and s["time"] is not None and s["time"] > 0.5, 30)
    states.close()
    early = [s for s in states.json(own_bus.keys.control_state) if s["epoch"] != epoch and s["time"] is not None
             and 0.1 < s["control_time"] < 0.45]
    assert early, "no state of the new epoch before the first move"
    for s in early:                          # (a stall of the shared machine may report the link lost: not checked)
        err = np.abs(np.subtract(s["joints_measured"], q0))
        assert err.max() < 0.03, (s["control_time"], robot.joint_names[int(err.argmax())], err.max())
        assert s["scenario"] == "hand_support_disturbance"
