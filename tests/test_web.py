"""The web UI without a browser: conversions, replies, the bus client and the app against a fake node.

The fake node is a Zenoh hub (a peer listening on a free loopback port) that plays the robot and
control nodes of docs/protocol.md just enough for the UI: it publishes ``P/robot/truth`` and
``P/control/state`` at 50 Hz, answers ``P/robot/info``, ``P/robot/mesh``, ``P/robot/world`` and
``P/control/info`` with the real producers' messages (:mod:`server.descriptions`), plays
``P/control/command``, and holds the ``P/alive/robot`` / ``P/alive/control`` liveliness tokens.
"""

from __future__ import annotations

import copy
import json
import socket
import threading
import time

import numpy as np
import pytest
import zenoh
from conftest import RERUN_ONCE

from seiko_teleop.server.bus import make_config
from seiko_teleop.server.protocol import Keys
from seiko_teleop.web.bus import BusClient, describe_reply
from seiko_teleop.web.frames import mat_to_wxyz, wxyz_to_xyzw, xyzw_to_mat, xyzw_to_wxyz

pytestmark = [pytest.mark.timeout(120), pytest.mark.live, RERUN_ONCE]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(pred, timeout=10.0, period=0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(period)
    return pred()


_DESCRIBED: dict = {}


def _descriptions(robot):
    """The real producers' P/robot/info and P/control/info and the mesh files, once per module."""
    if id(robot) not in _DESCRIBED:
        from seiko_teleop.server.descriptions import control_info, mesh_files, robot_description
        from seiko_teleop.server.protocol import SensorLayout
        _DESCRIBED[id(robot)] = (robot_description(robot, SensorLayout.from_robot(robot), 1, None),
                                 control_info(robot), mesh_files(robot))
    return _DESCRIBED[id(robot)]


class FakeNodes:
    """Robot + control nodes in one Zenoh peer that listens on ``endpoint``."""

    def __init__(self, robot, prefix="webtest", world=None):
        self.robot = robot
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.k = Keys(prefix)
        conf = make_config(listen=[self.endpoint])
        self.session = zenoh.open(conf)
        self.world = world if world is not None else [
            {"type": "wall", "position": [0.6, 0.35, 1.0], "normal": [-1, 0, 0], "size": [1.0, 1.0]}]
        self.commands: list[dict] = []
        self.lock = threading.Lock()
        q = robot.q_default.copy()
        self.q = q
        import pinocchio as pin
        data = robot.model.createData()
        pin.framesForwardKinematics(robot.model, data, q)
        self.state = {"protocol": 1, "time": 0.0, "mode": "seiko", "robot_link": "ok", "contacts": {},
                      "effectors": {}, "q_desired": q.tolist(), "torque_ratio": [0.1] * robot.n,
                      "solver": {"retargeting": "solved", "controller": "solved", "faults": 0,
                                 "retargeting_ms": 0.3, "controller_ms": 0.3, "tick_ms": 0.8, "tick_hz": 500.0,
                                 "deadline_misses": 0}, "recording": None}
        for name, eff in robot.effectors.items():
            M = data.oMf[robot.frame_ids[name]]
            quat = pin.Quaternion(M.rotation).coeffs().tolist()
            support = eff.kind == "plane"
            self.state["contacts"][name] = {
                "phase": "enabled" if support else "disabled", "enabled": support,
                "force_desired": [0, 0, 440.0] if support else [0, 0, 0],
                "force_measured": [1, 0, 430.0] if support else [0, 0, 0],
                "cop_desired": [0.0, 0.0] if support else None, "cop_measured": [0.01, 0.0] if support else None,
                "push_force": None, "rotation": M.rotation.tolist()}
            self.state["effectors"][name] = {"target": M.translation.tolist(), "target_quaternion": quat,
                                             "desired": M.translation.tolist(), "desired_quaternion": quat,
                                             "saturated": False}
        self.tokens = {n: self.session.liveliness().declare_token(self.k.alive(n)) for n in ("robot", "control")}
        from seiko_teleop.server.descriptions import mesh_reply, world_message
        self.info, self.control_info, meshes = _descriptions(robot)
        self.world_message = world_message(self.world)
        self.mesh = lambda request: mesh_reply(meshes, request)
        self._qbl = [self.session.declare_queryable(self.k.control_command, zenoh.handlers.FifoChannel(64)),
                     self.session.declare_queryable(self.k.robot_world, zenoh.handlers.FifoChannel(8)),
                     self.session.declare_queryable(self.k.robot_info, zenoh.handlers.FifoChannel(8)),
                     self.session.declare_queryable(self.k.robot_mesh, zenoh.handlers.FifoChannel(64)),
                     self.session.declare_queryable(self.k.control_info, zenoh.handlers.FifoChannel(8))]
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._serve, args=(qb,), daemon=True) for qb in self._qbl]
        self._threads.append(threading.Thread(target=self._publish, daemon=True))
        for t in self._threads:
            t.start()

    def _serve(self, queryable):
        while not self._stop.is_set():
            try:
                query = queryable.try_recv()
            except zenoh.ZError:
                return
            if query is None:
                time.sleep(0.005)
                continue
            with query:
                key = str(query.key_expr)
                if key.endswith("robot/mesh"):
                    answer = self.mesh(json.loads(query.payload.to_bytes()))
                    if isinstance(answer, bytes):
                        query.reply(query.key_expr, answer, encoding=zenoh.Encoding.APPLICATION_OCTET_STREAM)
                    else:
                        query.reply(query.key_expr, json.dumps(answer), encoding=zenoh.Encoding.APPLICATION_JSON)
                    continue
                described = {"robot/world": self.world_message, "robot/info": self.info,
                             "control/info": self.control_info}
                if key.split("/", 1)[1] in described:
                    query.reply(query.key_expr, json.dumps(described[key.split("/", 1)[1]]))
                    continue
                cmd = json.loads(query.payload.to_bytes())
                query.reply(query.key_expr, json.dumps(self.apply(cmd)))

    def apply(self, cmd: dict) -> dict:
        with self.lock:
            self.commands.append(cmd)
            kind, eff = cmd.get("type"), cmd.get("effector")
            contacts, effs = self.state["contacts"], self.state["effectors"]
            if kind in ("move", "contact", "push") and eff not in contacts:
                return {"ok": False, "protocol": 1, "error": {"field": f"{kind}.effector",
                                                              "message": f"unknown effector {eff!r}"}}
            if kind == "move":
                if contacts[eff]["phase"] in ("enabling", "enabled", "disabling"):
                    return {"ok": False, "protocol": 1, "error": {"field": "move.effector",
                                                                  "message": f"{eff} is in contact"}}
                effs[eff]["target"] = list(cmd["position"])
                d = np.asarray(cmd["position"]) - np.asarray(effs[eff]["desired"])
                step = d if np.linalg.norm(d) < 0.3 else 0.3 * d / np.linalg.norm(d)
                effs[eff]["desired"] = (np.asarray(effs[eff]["desired"]) + step).tolist()
                effs[eff]["saturated"] = bool(np.linalg.norm(d) > 0.3)
            elif kind == "contact":
                contacts[eff]["phase"] = "enabling" if cmd["enabled"] else "disabling"
                contacts[eff]["enabled"] = bool(cmd["enabled"])
            elif kind == "push":
                f = cmd.get("normal_force")
                if f is not None and f < 0:
                    return {"ok": False, "protocol": 1, "error": {"field": "push.normal_force",
                                                                  "message": "must be >= 0 N"}}
                contacts[eff]["push_force"] = f
                if f is not None:
                    contacts[eff]["force_desired"] = [0, 0, float(f)]
            elif kind == "controller":
                self.state["mode"] = cmd["mode"]
            return {"ok": True, "protocol": 1, "type": kind, "result": {}}

    def _publish(self):
        truth_pub = self.session.declare_publisher(self.k.robot_truth)
        state_pub = self.session.declare_publisher(self.k.control_state)
        t0 = time.monotonic()
        while not self._stop.is_set():
            t = time.monotonic() - t0
            with self.lock:
                self.state["time"] = t
                state = copy.deepcopy(self.state)
            truth = {"time": t, "base_position": self.q[:3].tolist(), "base_quaternion": self.q[3:7].tolist(),
                     "com": [0, 0, 0.9], "fell": False, "fall_time": None, "q": self.q.tolist()}
            try:
                truth_pub.put(json.dumps(truth))
                if "control" in self.tokens:
                    state_pub.put(json.dumps(state))
            except zenoh.ZError:
                return
            self._stop.wait(0.02)

    def kill_control(self):
        self.tokens.pop("control").undeclare()

    def close(self):
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2)
        for tok in self.tokens.values():
            tok.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def robot():
    from seiko_teleop.controller.robot import load_robot
    return load_robot()


@pytest.fixture
def nodes(robot):
    n = FakeNodes(robot)
    yield n
    n.close()


# --- pure helpers ----------------------------------------------------------------------------------
def test_quaternion_border_conversions_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        assert np.allclose(wxyz_to_xyzw(xyzw_to_wxyz(q)), q)
        w = mat_to_wxyz(xyzw_to_mat(q))
        assert np.allclose(w, xyzw_to_wxyz(q)) or np.allclose(w, -xyzw_to_wxyz(q))
    assert np.allclose(xyzw_to_wxyz([0, 0, 0, 1]), [1, 0, 0, 0])


def test_the_robot_from_the_bus_messages_poses_the_frames_as_the_controller(robot):
    """The UI's robot (the URDF text and frame placements of P/robot/info, nothing of the project's
    model code) puts every effector frame where the controller's model does: a random posture,
    1e-9 m / 1e-9 of the rotation."""
    import pinocchio as pin

    from seiko_teleop.server.messages import ControlInfo, RobotDescription
    from seiko_teleop.web.robot_model import RobotView
    info, control, _ = _descriptions(robot)
    view = RobotView.from_messages(RobotDescription.model_validate(info), ControlInfo.model_validate(control))
    assert view.joint_names == list(robot.joint_names) and list(view.effectors) == list(robot.effectors)
    assert np.allclose(view.q_default, robot.q_default, atol=0)
    q = pin.randomConfiguration(robot.model, -np.ones(robot.model.nq), np.ones(robot.model.nq))
    data, mine = robot.model.createData(), view.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    pin.forwardKinematics(view.model, mine, q)
    for name, M in view.frame_poses(mine).items():
        ref = data.oMf[robot.frame_ids[name]]
        assert np.allclose(M.translation, ref.translation, atol=1e-9), name
        assert np.allclose(M.rotation, ref.rotation, atol=1e-9), name


def test_reply_descriptions_name_the_field():
    ok = describe_reply({"type": "push"}, {"ok": True, "protocol": 1, "type": "push", "result": {}})
    assert ok.ok and ok.message == "push: ok"
    bad = describe_reply({"type": "push"}, {"ok": False, "protocol": 1,
                                            "error": {"field": "push.normal_force", "message": "must be >= 0 N"}})
    assert not bad.ok and bad.field == "push.normal_force" and "push.normal_force" in bad.message
    none = describe_reply({"type": "move"}, None, "move: no reply from the control node within 3 s")
    assert not none.ok and "no reply" in none.message


def test_world_objects_accepts_a_list_or_a_wrapped_list():
    from seiko_teleop.web.app import world_objects
    assert world_objects([{"type": "box"}]) == [{"type": "box"}]
    assert world_objects({"protocol": 1, "world": []}) == []
    assert world_objects({"ok": False}) is None


def test_torque_bars_show_the_most_loaded_joints():
    from seiko_teleop.web.plots import torque_bars_html
    page = torque_bars_html(["a", "b", "c"], [0.2, 0.95, 0.5], n=2)
    assert page.index(">b<") < page.index(">c<") and ">a<" not in page
    assert "95%" in page and "#d62828" in page          # over 90 % of the limit: red


# --- the bus client against the fake nodes ----------------------------------------------------------
def test_bus_client_reads_streams_liveliness_and_sends_commands(nodes):
    bus = BusClient(make_config(connect=[nodes.endpoint]), prefix="webtest")
    try:
        assert wait_for(lambda: {"robot", "control"} <= bus.alive()), bus.alive()
        assert wait_for(lambda: bus.latest("state")[1] is not None)
        seq, state, age = bus.latest("state")
        assert state["mode"] == "seiko" and age < 1.0
        assert bus.query_json(bus.keys.robot_world)["world"][0]["type"] == "wall"
        bus.send({"type": "push", "effector": "left_hand", "normal_force": -1.0})
        bus.send({"type": "contact", "effector": "left_hand", "enabled": True})
        replies = wait_for(lambda: bus.pop_replies() if len(nodes.commands) >= 2 else None)
        replies += wait_for(lambda: bus.pop_replies(), timeout=2) or []
        assert [r.ok for r in replies] == [False, True]
        assert replies[0].field == "push.normal_force"
        nodes.kill_control()
        assert wait_for(lambda: "control" not in bus.alive())
        assert "robot" in bus.alive()
    finally:
        bus.close()


def test_coalesced_commands_keep_only_the_newest(nodes):
    bus = BusClient(make_config(connect=[nodes.endpoint]), prefix="webtest")
    real, gate = bus._query_command, threading.Event()

    def held(command):                        # the first command waits: the burst piles up behind it
        gate.wait(5)
        return real(command)
    bus._query_command = held
    try:
        assert wait_for(lambda: "control" in bus.alive())
        bus.send({"type": "controller", "mode": "seiko"})
        for x in np.linspace(0.3, 0.5, 30):
            bus.send({"type": "move", "effector": "left_hand", "position": [float(x), 0.3, 1.0], "speed": 0.1},
                     coalesce="move/left_hand")
        gate.set()
        assert wait_for(lambda: len(nodes.commands) >= 2)
        time.sleep(0.3)
        moves = [c for c in nodes.commands if c["type"] == "move"]
        assert len(moves) == 1 and moves[0]["position"][0] == pytest.approx(0.5)
    finally:
        bus.close()


# --- the app, headless ------------------------------------------------------------------------------
@pytest.fixture
def app(nodes):
    from seiko_teleop.web.app import WebApp, parse_args
    a = WebApp(parse_args(["--port", str(free_port()), "--connect", nodes.endpoint, "--prefix", "webtest",
                           "--quiet"]))
    thread = threading.Thread(target=a.run, daemon=True)
    thread.start()
    yield a
    a.close()
    thread.join(timeout=5)


def test_app_mirrors_the_bus_state_into_the_scene_and_panels(app, nodes, robot):
    # both in one wait: the UI loop writes the panels one after the other
    assert wait_for(lambda: 'data-phase="enabled"' in app.contacts.phase_md["left_foot"].content
                    and 'data-phase="disabled"' in app.contacts.phase_md["left_hand"].content), \
        (app.contacts.phase_md["left_foot"].content, app.contacts.phase_md["left_hand"].content)
    # push sliders span what the backend accepts
    for name, e in robot.effectors.items():
        slider = app.contacts.push[name]
        assert (slider.min, slider.max) == (e.normal_force_min, e.normal_force_max)
    # the world arrives from P/robot/world
    assert wait_for(lambda: len(app.scene.world) == 1)
    # gizmos follow the state's targets; feet are locked (in contact), hands free
    target = np.asarray(nodes.state["effectors"]["left_hand"]["target"])
    g = app.scene.targets.gizmos["left_hand"]
    assert wait_for(lambda: np.allclose(g.position, target, atol=1e-4))
    assert app.scene.targets.locked["left_foot"] and not app.scene.targets.locked["left_hand"]
    assert app.scene.targets.gizmos["left_foot"].disable_axes
    # foot force arrows: 1 mm/N from the sole
    arrow = app.scene._arrows["left_foot", "desired"]
    assert wait_for(lambda: arrow.visible)
    length = np.linalg.norm(arrow.points[0, 1] - arrow.points[0, 0])
    assert length == pytest.approx(0.44, abs=1e-3)
    # connection indicator: green, then red when the control node's token goes away
    assert wait_for(lambda: 'data-node="control" data-state="up"' in app.status.connection.content)
    nodes.kill_control()
    assert wait_for(lambda: 'data-node="control" data-state="down"' in app.status.connection.content)


def test_app_target_input_sends_a_move_and_shows_saturation(app, nodes):
    assert wait_for(lambda: app.scene.targets.gizmos["left_hand"].visible)
    start = np.asarray(nodes.state["effectors"]["left_hand"]["target"])
    goal = start + [0.6, 0.0, 0.0]                       # the fake saturates beyond 0.3 m
    assert app.scene.targets.move_to("left_hand", goal)
    assert wait_for(lambda: any(c["type"] == "move" for c in nodes.commands))
    move = [c for c in nodes.commands if c["type"] == "move"][-1]
    assert np.allclose(move["position"], goal) and len(move["orientation"]) == 4
    assert wait_for(lambda: app.scene.targets.saturated["left_hand"])
    assert app.scene.targets._lines["left_hand"].visible
    # a locked gizmo refuses the deterministic path too
    assert not app.scene.targets.move_to("left_foot", [0, 0, 0])


def test_app_shows_every_reply(app, nodes):
    app.bus.send({"type": "push", "effector": "left_hand", "normal_force": -5.0})
    assert wait_for(lambda: app.status.last_reply is not None)
    assert 'data-ok="false"' in app.status.reply.content
    assert 'data-field="push.normal_force"' in app.status.reply.content


def test_gizmo_drag_sends_rate_limited_moves_composing_the_rotation(app, nodes):
    import asyncio
    from types import SimpleNamespace

    from seiko_teleop.web.frames import mat_to_wxyz, xyzw_to_mat
    targets = app.scene.targets
    assert wait_for(lambda: targets.gizmos["left_hand"].visible and "left_hand" in targets._target_R)
    sent = []
    targets.send = lambda cmd, coalesce=None: sent.append(cmd)
    cb = targets.gizmos["left_hand"]._impl_aux.update_cb[0]
    R_t0 = targets._target_R["left_hand"].copy()
    p0 = np.asarray(nodes.state["effectors"]["left_hand"]["target"])
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])      # 90° about world z

    def event(phase, position, R):
        return SimpleNamespace(client=object(), phase=phase,
                               target=SimpleNamespace(position=np.asarray(position), wxyz=mat_to_wxyz(R)))

    def cb_sync(callback):                    # the callbacks are ``async def`` (viser awaits them in order)
        return lambda ev: asyncio.run(callback(ev))
    cb = cb_sync(cb)
    cb(event("start", p0, np.eye(3)))
    for i in range(20):                               # 20 updates within far less than 20 × 50 ms
        cb(event("update", p0 + [0.005 * i, 0, 0], np.eye(3)))
    cb(event("end", p0 + [0.1, 0, 0], Rz))
    assert 2 <= len(sent) <= 4, len(sent)             # start (due), maybe one more, and the release
    last = sent[-1]
    assert np.allclose(last["position"], p0 + [0.1, 0, 0])
    assert np.allclose(xyzw_to_mat(last["orientation"]), Rz @ R_t0, atol=1e-9)
    assert last["speed"] == pytest.approx(targets.speed)
    # a locked (in-contact) effector's gizmo sends nothing
    sent.clear()
    cbf = cb_sync(targets.gizmos["left_foot"]._impl_aux.update_cb[0])
    cbf(event("start", [0, 0, 0], np.eye(3)))
    cbf(event("end", [0.1, 0, 0], np.eye(3)))
    assert sent == []


def test_gizmo_update_after_end_leaves_the_drag_ended(app, nodes):
    """A late "update" (handled after the release) neither restarts the drag nor sends a move; the
    gizmo follows the state's target again after HOLD and a new drag takes the rotation reference
    from its own start. Events are viser's own TransformControlsEvent on the real handle, through
    the callback viser registered."""
    import asyncio
    import inspect

    import viser

    from seiko_teleop.web import targets as targets_mod
    targets = app.scene.targets
    assert wait_for(lambda: targets.gizmos["left_hand"].visible and "left_hand" in targets._target_R)
    sent = []
    targets.send = lambda cmd, coalesce=None: sent.append(cmd)
    handle = targets.gizmos["left_hand"]
    cb = handle._impl_aux.update_cb[0]
    assert inspect.iscoroutinefunction(cb)          # awaited on viser's loop: phases stay in order
    client = next(iter(app.server.get_clients().values()), None) or object()

    def fire(phase):
        asyncio.run(cb(viser.TransformControlsEvent(client=client, client_id=0, target=handle, phase=phase)))
    fire("start")
    assert targets._dragging["left_hand"]
    fire("end")
    n = len(sent)
    assert n >= 1 and not targets._dragging["left_hand"]
    fire("update")                                  # late: after the release
    assert not targets._dragging["left_hand"], "a late update restarted the drag"
    assert "left_hand" not in targets._drag_start
    assert len(sent) == n, "a late update sent a move"
    fire("end")                                     # a duplicate end is harmless too
    assert not targets._dragging["left_hand"] and len(sent) == n
    # once the hold has passed, the gizmo follows the state's target again
    targets._last_user["left_hand"] -= targets_mod.HOLD + 0.1
    p_target = np.asarray(nodes.state["effectors"]["left_hand"]["target"])
    handle.position = p_target + [0.2, 0.0, 0.0]
    assert wait_for(lambda: np.allclose(handle.position, p_target, atol=1e-4)), handle.position


# --- viser's message buffers, woken from other threads ---------------------------------------------
def test_loop_event_set_from_other_threads_always_wakes_the_loop():
    import asyncio

    from seiko_teleop.web.viser_events import LoopEvent
    loop = asyncio.new_event_loop()
    event, done = LoopEvent(loop), threading.Event()

    async def consumer():                   # viser's window generator: wait, clear, repeat
        woken = 0
        while not done.is_set():
            await asyncio.wait_for(event.wait(), 10.0)
            event.clear()
            woken += 1
        return woken

    def producer():                         # the UI loop, pushing messages
        for _ in range(3000):
            event.set()
    try:
        task = loop.create_task(consumer())
        threads = [threading.Thread(target=producer) for _ in range(2)]
        runner = threading.Thread(target=loop.run_until_complete, args=(task,))
        runner.start()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        done.set()
        event.set()
        runner.join(timeout=15)
        assert not runner.is_alive() and task.result() >= 1
    finally:
        loop.close()


def test_the_app_guards_viser_buffers(app):
    from seiko_teleop.web.viser_events import LoopEvent
    assert isinstance(app.server._websock_server._broadcast_buffer.message_event, LoopEvent)
