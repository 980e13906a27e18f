"""Bad input to the live-service nodes: a clear error naming the field, or a defined safe behaviour,
and the node keeps running. Real components: the nodes of ``server/nodes/`` built in this process on
a private Zenoh hub (real sessions, queries and publications), the real control pipeline, MuJoCo and
Rerun. Each test sends the bad input over the bus and then checks that the next good input still
works.
"""

from __future__ import annotations

import json
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from conftest import RERUN_ONCE

from seiko_teleop.server.bus import Bus
from seiko_teleop.server.nodes.harness import free_port
from seiko_teleop.server.nodes.state import STATS_WINDOW, Timing
from seiko_teleop.server.protocol import SENSOR_MAGIC, FrameWriter, SensorLayout

pytestmark = [pytest.mark.timeout(180), pytest.mark.live, RERUN_ONCE]


@pytest.fixture(scope="module")
def hub():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Bus("bus", "robustness_hub", listen=[endpoint]):
        yield endpoint


@pytest.fixture
def prefix():
    return f"rb_{uuid.uuid4().hex[:8]}"


def client(hub: str, prefix: str, name: str = "") -> Bus:
    return Bus(name, prefix, connect=[hub])


def wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def routed(bus: Bus, *keys: str, timeout: float = 20.0) -> None:
    """Wait until the hub routes a query on each key to a queryable: a node built in this process
    declares its queryables at once, but a query sent before the hub has the route gets no answer."""
    for key in keys:
        querier = bus.session.declare_querier(key)
        try:
            wait_for(lambda q=querier: q.matching_status.matching, timeout, f"a route to {key}")
        finally:
            querier.undeclare()


class Collector:
    """Every sample of some keys (the callback only copies)."""

    def __init__(self, bus: Bus, *keys: str):
        self.samples: dict[str, list[bytes]] = {k: [] for k in keys}
        self._subs = [bus.session.declare_subscriber(k, lambda s, k=k: self.samples[k].append(s.payload.to_bytes()))
                      for k in keys]

    def json(self, key: str) -> list[dict]:
        return [json.loads(raw) for raw in self.samples[key]]

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


class Running:
    """``node.run(stop)`` on a thread; ``close()`` stops it and joins."""

    def __init__(self, node, *args):
        self.stop = threading.Event()
        self.thread = threading.Thread(target=node.run, args=(self.stop, *args), daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10.0)


# --- 1. P/control/stats?last=N ---------------------------------------------------------------------
def test_timing_summary_caps_last_to_the_window_and_refuses_non_positive_values():
    timing = Timing(0.002)
    n = STATS_WINDOW + 10
    for i in range(n):                                   # tick i takes i ms: the oldest 10 are overwritten
        timing.add(float(i), 0.5, 0.1)
    s = timing.summary(last=2 * STATS_WINDOW)
    assert s["window"] == STATS_WINDOW, s["window"]
    assert s["tick_ms_max"] == n - 1 and s["tick_ms_p50"] == np.median(np.arange(10, n, dtype=float))
    assert timing.summary()["window"] == STATS_WINDOW
    assert timing.summary(last=100)["tick_ms_p50"] == np.median(np.arange(n - 100, n, dtype=float))
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="last"):
            timing.summary(last=bad)


def test_stats_query_names_last_for_bad_values_and_caps_large_ones(robot, hub, prefix):
    from seiko_teleop.server.nodes.control import ControlNode

    with client(hub, prefix, "control") as bus, client(hub, prefix) as asker:
        node = ControlNode(bus, robot)
        for i in range(STATS_WINDOW + 10):
            node.timing.add(1.0 + 1e-4 * i, 1.5, 0.5)
        key = f"{prefix}/control/stats"
        for bad in ("-3", "0", "abc", "1.5", ""):
            r = asker.request(f"{key}?last={bad}", timeout=10.0)
            assert r is not None and r["ok"] is False, (bad, r)
            assert r["error"]["field"] == "last" and r["error"]["kind"] == "invalid", (bad, r)
            assert "≥ 1" in r["error"]["message"], (bad, r)
        r = asker.request(f"{key}?last=1000000", timeout=10.0)
        assert r["window"] == STATS_WINDOW and r["ticks"] == STATS_WINDOW + 10, r
        assert r["tick_errors"] == 0 and r["init_failures"] == 0
        assert asker.request(f"{key}?last=20", timeout=10.0)["window"] == 20
        assert asker.request(key, timeout=10.0)["window"] == STATS_WINDOW


# --- 2. velocity.duration ---------------------------------------------------------------------------
def test_a_velocity_longer_than_one_second_is_refused_naming_duration(robot, hub, prefix):
    from seiko_teleop.server.nodes.control import ControlNode

    with client(hub, prefix, "control") as bus, client(hub, prefix) as asker:
        ControlNode(bus, robot)
        cmd = {"type": "velocity", "effector": "left_hand", "linear": [0.0, 0.0, 0.01]}
        r = asker.request(asker.keys.control_command, {**cmd, "duration": 1e9}, timeout=5.0)
        assert r["ok"] is False and r["type"] == "velocity", r
        assert r["error"]["field"] == "velocity.duration" and r["error"]["kind"] == "invalid", r
        assert "at most 1.0 s" in r["error"]["message"], r
        # a valid duration passes validation and reaches the link check (no robot here)
        r = asker.request(asker.keys.control_command, {**cmd, "duration": 1.0}, timeout=5.0)
        assert r["error"]["field"] == "robot_link" and r["error"]["kind"] == "unavailable", r


# --- 3. the recorder survives malformed messages ----------------------------------------------------
def test_the_recorder_drops_malformed_messages_and_records_the_next_valid_ones(robot, hub, prefix, tmp_path):
    from seiko_teleop.server.nodes.control import ControlNode
    from seiko_teleop.server.nodes.recorder import RecorderNode
    from seiko_teleop.server.recording import RecordingReader

    with client(hub, prefix, "recorder") as rbus, client(hub, prefix) as bus, \
            client(hub, f"{prefix}_tpl", "control") as tbus:
        template = ControlNode(tbus, robot).state()          # a real state message (no robot: time null)
        node = RecorderNode(rbus, robot, tmp_path, meshes=False)
        run = Running(node)
        try:
            r = bus.request(bus.keys.recorder_request, {"action": "start", "name": "bad_messages"}, timeout=10.0)
            assert r["ok"], r
            pub_state = bus.json_publisher(bus.keys.control_state)
            pub_events = bus.json_publisher(bus.keys.control_events)
            time.sleep(0.5)                                      # the recorder's subscribers are matched

            def state(t: float) -> dict:
                return {**json.loads(json.dumps(template)), "time": t, "epoch": 7}

            def put(pub, payload) -> None:
                pub.put(payload if isinstance(payload, bytes) else json.dumps(payload).encode())
                time.sleep(0.02)

            for k in range(5):
                put(pub_state, state(1.0 + 0.02 * k))
            null_quat = state(1.1)
            null_quat["effectors"]["left_hand"]["target_quaternion"] = None
            nan_quat = state(1.11)
            nan_quat["effectors"]["right_hand"]["desired_quaternion"] = [None, None, None, None]
            zero_quat = state(1.12)
            zero_quat["effectors"]["left_hand"]["desired_quaternion"] = [0, 0, 0, 0]
            no_contacts = state(1.13)
            del no_contacts["contacts"]
            for bad in (b'{"protocol": 1, "time": ', null_quat, nan_quat, zero_quat, no_contacts, [1, 2],
                        {**state(1.14), "time": "soon"}):
                put(pub_state, bad)
            put(pub_events, {"protocol": 1, "time": 1.15, "level": "INFO"})          # no text
            put(pub_events, {"protocol": 1, "time": 1.16, "level": "INFO", "text": "still recording"})
            for k in range(5):
                put(pub_state, state(1.2 + 0.02 * k))

            def ten_samples():
                s = bus.request(bus.keys.recorder_request, {"action": "status"}, timeout=10.0)
                return s if s["result"].get("samples") == 10 else None
            status = wait_for(ten_samples, 20.0, "10 samples recorded")
            assert status["result"]["bad_messages"] == 8, status
            assert run.thread.is_alive()
            r = bus.request(bus.keys.recorder_request, {"action": "stop"}, timeout=10.0)
            assert r["ok"] and r["result"]["samples"] == 10, r
        finally:
            run.close()
    with RecordingReader(tmp_path / "bad_messages.rrd") as rec:
        df = rec.dataframe()
    from test_recording import column
    t, _ = column(df, "/effectors/left_hand/position/target")
    expected = [1.0 + 0.02 * k for k in range(5)] + [1.2 + 0.02 * k for k in range(5)]
    assert np.allclose(np.sort(t), expected), t          # the valid ones, and none of the malformed ones


# --- 4. reset without a scenario: the current one on both nodes ------------------------------------
def test_a_reset_without_a_scenario_restarts_both_nodes_with_the_current_one(robot, hub, prefix):
    from seiko_teleop.server.nodes.control import ControlNode
    from seiko_teleop.server.nodes.robot import RobotNode
    from seiko_teleop.server.runner import initial_posture
    from seiko_teleop.server.scenario import load_scenario

    scn = load_scenario("hand_support_disturbance")
    arm = [robot.joint_names.index(n) for n in scn.initial.joints]
    q0 = initial_posture(robot, scn)[7:]
    with client(hub, prefix, "robot") as robus, client(hub, prefix, "control") as cbus, client(hub, prefix) as bus:
        robot_node = RobotNode(robus, robot, scn)
        control = ControlNode(cbus, robot, scenario=scn)
        run = Running(robot_node)
        try:
            routed(bus, bus.keys.control_command, bus.keys.robot_info, bus.keys.robot_world, bus.keys.robot_request)
            epoch = robot_node.epoch
            for payload in ({"type": "reset"}, {"type": "reset", "scenario": None}):
                r = bus.request(bus.keys.control_command, payload, timeout=15.0)
                assert r["ok"] and r["result"]["scenario"] == "hand_support_disturbance", (payload, r)
                assert r["result"]["epoch"] != epoch
                epoch = r["result"]["epoch"]
                info = bus.request(bus.keys.robot_info, timeout=10.0)
                assert info["scenario"] == "hand_support_disturbance" and info["epoch"] == epoch, info
                world = bus.request(bus.keys.robot_world, timeout=10.0)["world"]
                assert [o["type"] for o in world] == ["box"], world
                q = robot_node.sim.q_pinocchio()[7:]
                assert np.abs(q[arm] - q0[arm]).max() < 0.05, np.abs(q[arm] - q0[arm])   # not the default arm
                assert control.scenario is scn
            # the robot node alone: absent or null means its current scenario; bad bodies name the field
            r = bus.request(bus.keys.robot_request, {"type": "reset", "scenario": None}, timeout=15.0)
            assert r["ok"] and r["result"]["scenario"] == "hand_support_disturbance", r
            r = bus.request(bus.keys.robot_request, {"type": "reset", "scenario": 5}, timeout=10.0)
            assert r["error"]["field"] == "reset.scenario" and r["error"]["kind"] == "invalid", r
            r = bus.request(bus.keys.robot_request, {"type": "reset", "scenery": "hand_push"}, timeout=10.0)
            assert r["error"] == {"field": "reset.scenery", "message": "unknown key", "kind": "invalid"}, r
            # a bus client names shipped scenarios, never files (even the shipped file by its path)
            path = str(Path(__file__).resolve().parents[1] / "scenarios" / "hand_push.yaml")
            r = bus.request(bus.keys.robot_request, {"type": "reset", "scenario": path}, timeout=10.0)
            assert r["error"]["field"] == "reset.scenario" and r["error"]["kind"] == "not_found", r
            assert run.thread.is_alive() and robot_node.scenario is not None
            assert robot_node.scenario.name == "hand_support_disturbance"
        finally:
            run.close()
            robot_node.close()


# --- 5. the control loop survives a failing tick and a failing initialisation ----------------------
class SensorSource:
    """Sensor frames of the real simulation at rest (``Simulation.read_sensors``), published on
    ``P/robot/sensors`` as the robot node does, with an optional mutation of the values."""

    def __init__(self, robot, bus: Bus):
        from seiko_teleop.server.nodes.robot import make_simulation

        self.layout = SensorLayout.from_robot(robot)
        self.writer = FrameWriter(SENSOR_MAGIC, self.layout.values)
        self.pub = bus.frame_publisher(bus.keys.robot_sensors)
        r, v, sl = make_simulation(robot).read_sensors(), np.zeros(self.layout.values), self.layout.slices
        for key in ("joint_positions", "joint_velocities", "joint_torques", "imu_quaternion", "imu_angular_velocity"):
            v[sl[key]] = getattr(r, key)
        for name, _ in self.layout.effectors:
            v[sl[f"wrench.{name}"]] = r.wrenches[name]
        self.good = v
        self.seq, self.time = 0, 0.0

    def send(self, epoch: int, frames: int, mutate=None, stop: threading.Event | None = None) -> None:
        """``frames`` frames of ``epoch``, one every 3 ms (2 ms of robot time each), or until ``stop``."""
        for _ in range(frames):
            if stop is not None and stop.is_set():
                return
            self.writer.values[:] = self.good
            if mutate is not None:
                mutate(self.writer.values, self.layout.slices)
            self.pub.put(self.writer.pack(self.seq, epoch, 0, self.time))
            self.seq, self.time = self.seq + 1, self.time + 0.002
            time.sleep(0.003)


def commands_of(c: Collector, key: str, epoch: int) -> list[int]:
    """The ``seq`` of every command frame of ``epoch`` received."""
    out = []
    for raw in c.samples[key]:
        seq, ep = np.frombuffer(raw, dtype="<u4", count=2, offset=4)
        if ep == epoch:
            out.append(int(seq))
    return out


def test_a_failing_initialisation_is_an_error_event_and_retried_at_the_next_frame(robot, hub, prefix):
    from seiko_teleop.server.nodes.control import ControlNode

    with client(hub, prefix, "control") as cbus, client(hub, prefix, "robot") as robus, client(hub, prefix) as bus:
        node = ControlNode(cbus, robot)
        run = Running(node)
        seen = Collector(bus, bus.keys.robot_commands, bus.keys.control_events)
        source = SensorSource(robot, robus)
        time.sleep(0.3)
        try:
            def zero_quaternion(v, sl):
                v[sl["imu_quaternion"]] = 0.0

            t0 = time.monotonic()
            source.send(7, 130, zero_quaternion)              # epoch 7 cannot be initialised from these
            time.sleep(0.1)
            failing_for = time.monotonic() - t0               # s (≈ 0.5 s; longer when the machine stalls)
            assert commands_of(seen, bus.keys.robot_commands, 7) == [], "commanded from a zero IMU quaternion"
            errors = [e["text"] for e in seen.json(bus.keys.control_events) if e["level"] == "ERROR"
                      and "initialisation" in e["text"]]
            assert any("initialisation for robot epoch 7 failed" in t and "zero length" in t and "retrying" in t
                       for t in errors), errors
            # one per second at most for a run of failures: 2 in the ≈ 0.5 s, 1 more per second of stall
            assert len(errors) <= max(2, 1 + int(failing_for)), (errors, failing_for)
            assert node.init_failures >= 50 and node.epoch is None
            state = node.state()
            assert state["robot_link"] == "lost" and "initialisation" in state["robot_link_reason"], state
            r = bus.request(bus.keys.control_command, {"type": "move", "effector": "left_hand", "delta": [0, 0, 0.01]},
                            timeout=10.0)
            assert r["error"]["field"] == "robot_link" and r["error"]["kind"] == "unavailable", r
            first_good, failures = source.seq, node.init_failures
            source.send(7, 200)                              # the same epoch, valid frames: initialised
            time.sleep(0.1)
            sent = commands_of(seen, bus.keys.robot_commands, 7)
            assert len(sent) > 50 and min(sent) >= first_good, (len(sent), sent[:3], first_good)
            texts = [e["text"] for e in seen.json(bus.keys.control_events)]
            assert any("robot epoch 7: control (re)initialised" in t for t in texts), texts
            assert any(t.startswith("robot link ok") for t in texts), texts
            assert node.epoch == 7 and node.init_failures == failures     # no failure with valid frames
            assert bus.request(f"{prefix}/control/stats", timeout=10.0)["init_failures"] == node.init_failures
        finally:
            seen.close()
            run.close()


def test_a_foreign_frame_with_a_new_epoch_leaves_control_and_the_operators_targets(robot, hub, prefix):
    """Issue 15 item 6: a sensor frame of a new epoch from another publisher re-initialised control
    and wiped the operator's contacts and targets. Now it is ignored while the robot's own epoch is
    still arriving, and taken over only once that has stopped for EPOCH_QUIET_S (a restart)."""
    from seiko_teleop.server.nodes.control import EPOCH_QUIET_S, ControlNode

    with client(hub, prefix, "control") as cbus, client(hub, prefix, "robot") as robus, \
            client(hub, prefix, "intruder") as ibus, client(hub, prefix) as bus:
        node = ControlNode(cbus, robot)
        run = Running(node)
        seen = Collector(bus, bus.keys.control_events)
        genuine, intruder = SensorSource(robot, robus), SensorSource(robot, ibus)
        time.sleep(0.3)
        ended = threading.Event()
        feeding = threading.Thread(target=genuine.send, args=(7, 10_000, None, ended), daemon=True)   # epoch 7
        feeding.start()
        try:
            deadline = time.monotonic() + 10
            while node.state()["robot_link"] != "ok":
                assert time.monotonic() < deadline and feeding.is_alive(), node.state()["robot_link_reason"]
                time.sleep(0.05)
            z0 = node.state()["effectors"]["left_hand"]["target"][2]          # m, the hand's target before
            session = node.state()["session"]
            r = bus.request(bus.keys.control_command, {"type": "move", "effector": "left_hand",
                                                       "delta": [0.0, 0.0, 0.05]}, timeout=10.0)
            assert r["ok"], r
            intruder.send(99, 40)                            # 40 frames of epoch 99 amid epoch 7's
            assert feeding.is_alive(), "epoch 7 stopped before the intruder was done"
            assert node.epoch == 7 and node.state()["session"] == session
            deadline = time.monotonic() + 20.0               # the target goes on to the operator's goal
            while abs(node.state()["effectors"]["left_hand"]["target"][2] - (z0 + 0.05)) > 1e-3:
                assert time.monotonic() < deadline and feeding.is_alive(), (z0, node.state()["effectors"]["left_hand"])
                time.sleep(0.05)
            texts = [e["text"] for e in seen.json(bus.keys.control_events)]
            assert not any("robot epoch 99" in t for t in texts), texts
            warned = [t for t in texts if t.startswith("sensor frame of epoch 99 ignored")]
            assert len(warned) == 1 and "another publisher" in warned[0], texts   # one per second at most
            stats = bus.request(f"{prefix}/control/stats", timeout=10.0)
            assert 1 <= stats["foreign_frames"] <= 40 and stats["epoch"] == 7, stats
            ended.set()                                      # epoch 7 ends: the robot "restarted"
            feeding.join(10)
            time.sleep(EPOCH_QUIET_S + 0.1)

            def zero_quaternion(v, sl):
                v[sl["imu_quaternion"]] = 0.0
            intruder.send(99, 20, zero_quaternion)           # the new epoch's first frames cannot initialise...
            assert node.epoch == 7 and node.init_failures >= 1
            intruder.send(99, 30)                            # ...and its next valid ones do, at once (< 0.25 s)
            assert node.epoch == 99
            texts = [e["text"] for e in seen.json(bus.keys.control_events)]
            assert any("robot epoch 99: control (re)initialised" in t for t in texts), texts
        finally:
            ended.set()
            feeding.join(15)
            seen.close()
            run.close()


def test_a_tick_that_raises_is_an_error_event_skipped_and_the_loop_goes_on(robot, hub, prefix):
    """The trigger: a scenario event that the dispatcher cannot apply and that raises something
    other than the stack's CommandError (a ``duration`` that is not a number, built with
    ``model_construct`` past the scenario validation) — an unexpected exception inside ``_tick``."""
    from seiko_teleop.server.nodes.control import ControlNode
    from seiko_teleop.server.scenario import Event, Scenario, Velocity

    bad = Event.model_construct(at=0.2, velocity=Velocity.model_construct(
        effector="left_hand", linear=(0.0, 0.0, 0.0), angular=(0.0, 0.0, 0.0), duration="long"))
    scn = Scenario(name="bad_event", duration=1e9, events=[bad])
    with client(hub, prefix, "control") as cbus, client(hub, prefix, "robot") as robus, client(hub, prefix) as bus:
        node = ControlNode(cbus, robot, scenario=scn)
        run = Running(node)
        seen = Collector(bus, bus.keys.robot_commands, bus.keys.control_events)
        source = SensorSource(robot, robus)
        time.sleep(0.3)
        try:
            source.send(9, 500)                             # robot time 0 → 1 s; the bad event at 0.2 s
            time.sleep(0.1)
            sent = commands_of(seen, bus.keys.robot_commands, 9)
            skipped = sorted(set(range(min(sent), source.seq)) - set(sent))
            after = [q for q in sent if q > 100]                 # after the frame of the bad event (seq ≥ 100)
            assert len(after) > 100 and max(sent) > source.seq - 20, (len(after), max(sent), source.seq)  # went on
            events = seen.json(bus.keys.control_events)
            errors = [e for e in events if e["level"] == "ERROR" and "link lost" not in e["text"]]   # (a stall here)
            assert len(errors) == 1 and "control tick failed" in errors[0]["text"], errors
            assert "TypeError" in errors[0]["text"] and "holds the last command" in errors[0]["text"]
            assert 0.2 - 1e-6 < errors[0]["time"] < 0.25, errors[0]
            assert any(t["text"].startswith("control ticks recovered") for t in events), events
            failed_seq = round(errors[0]["time"] / 0.002)
            assert failed_seq in skipped, (failed_seq, skipped[:10])   # no command for the failed frame
            assert node.tick_errors == 1 and node.state()["solver"]["tick_errors"] == 1
            assert bus.request(f"{prefix}/control/stats", timeout=10.0)["tick_errors"] == 1
        finally:
            seen.close()
            run.close()


# --- 6. the robot node's field paths --------------------------------------------------------------
def test_the_robot_node_names_list_fields_with_brackets(robot, hub, prefix):
    from seiko_teleop.server.nodes.robot import RobotNode

    with client(hub, prefix, "robot") as robus, client(hub, prefix) as bus:
        node = RobotNode(robus, robot)
        run = Running(node)
        try:
            r = bus.request(bus.keys.robot_request, {"type": "disturbance", "body": "torso",
                                                     "force": [1.0, "x", 0.0], "duration": 0.1}, timeout=10.0)
            assert r["ok"] is False and r["error"]["field"] == "disturbance.force[1]", r
            assert r["error"]["kind"] == "invalid" and "number" in r["error"]["message"], r
            r = bus.request(bus.keys.robot_request, {"type": "disturbance", "body": "torso",
                                                     "force": [1.0, 0.0, None], "duration": 0.1}, timeout=10.0)
            assert r["error"]["field"] == "disturbance.force[2]", r
            r = bus.request(bus.keys.robot_request, {"type": "disturbance", "body": "torso", "force": [1.0, 0.0, 0.0],
                                                     "duration": 0.1, "colour": "red"}, timeout=10.0)
            assert r["error"] == {"field": "disturbance.colour", "message": "unknown key", "kind": "invalid"}, r
            r = bus.request(bus.keys.robot_request, {"type": "disturbance", "body": "tail", "force": [1.0, 0.0, 0.0],
                                                     "duration": 0.1}, timeout=10.0)
            assert r["error"]["field"] == "disturbance.body" and "tail" in r["error"]["message"], r
            r = bus.request(bus.keys.robot_request, {"type": "disturbance", "body": "torso", "force": [5.0, 0.0, 0.0],
                                                     "duration": 0.05}, timeout=10.0)
            assert r["ok"] and r["result"]["body"] == "torso", r
            assert run.thread.is_alive()
        finally:
            run.close()
            node.close()


def test_the_state_gives_each_contact_the_frame_its_forces_are_in(robot):
    """A foot's forces are in its sole frame, a hand's in its contact frame: the state's ``rotation``
    must be that frame in the world (it was the identity for feet, so the UI drew a yawed foot's
    force in world axes)."""
    from seiko_teleop.controller.pipeline import ControlPipeline
    from seiko_teleop.server.nodes.state import snapshot

    pipeline = ControlPipeline(robot, "open_loop")
    q = robot.q_default.copy()
    yaw = 0.3                                                   # rad about z: the whole robot yawed
    q[3:7] = [0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)]
    pipeline.reset(q, ["left_foot", "right_foot", "left_hand"], {"left_hand": np.array([-1.0, 0.0, 0.0])})
    snap = snapshot(pipeline, None, None, None, None)
    rt = pipeline.retargeter
    for foot in ("left_foot", "right_foot"):
        R = snap["contacts"][foot]["rotation"]
        np.testing.assert_allclose(R, rt.effector_pose(foot).rotation, atol=1e-12)
        assert abs(np.arctan2(R[1, 0], R[0, 0]) - yaw) < 0.05       # rad: the sole is yawed, not the world
    np.testing.assert_allclose(snap["contacts"]["left_hand"]["rotation"][:, 2], [-1.0, 0.0, 0.0], atol=1e-12)
