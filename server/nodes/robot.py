"""The robot node: ``sim.Simulation`` paced to wall-clock time at 500 Hz on the bus.

Each period ``k`` (``dt`` = 2 ms, starting at ``t0 + k·dt``): take the newest joint command
(``P/robot/commands``, this robot's ``epoch``), waiting up to 0.3 ms into the period for the one
answering sensor frame ``k − 1``; step the simulation one control period; publish sensor frame
``k`` (``P/robot/sensors``); sleep until the next period. The control loop thus has one period
(≈ 1.9 ms after the frame is out) to answer. A period whose step ends after ``t0 + (k+1)·dt`` is a
*deadline miss*; a period stepped without the command answering the previous frame is a *late
command* (the newest command is used, one period older). A period that ends more than half a
period late restarts the schedule from now (``resyncs``): the simulation pauses rather than
stepping periods back to back, which would outrun the control loop.
With no command for 50 ms the servos keep the last command and the node reports ``holding``.

A hardware driver replaces this module by serving the same keys (``docs/protocol.md``).
"""

from __future__ import annotations

import gc
import random
import threading
import time
from collections import deque

import numpy as np

from seiko_teleop.server.bus import Bus, Latest, query_json, query_object, serve_queries
from seiko_teleop.server.command_bounds import CommandBounds, check_bounds
from seiko_teleop.server.descriptions import mesh_files, mesh_reply, model_description, robot_description, world_message
from seiko_teleop.server.nodes.commands import first_error
from seiko_teleop.server.nodes.state import RollingWindow
from seiko_teleop.server.protocol import (
    COMMAND_MAGIC,
    FLAG_FELL,
    FLAG_HOLDING,
    LINK_TIMEOUT_S,
    PROTOCOL,
    SENSOR_MAGIC,
    FrameError,
    FrameWriter,
    SensorLayout,
    error_reply,
    floats,
    ok_reply,
    protocol_ok,
    read_frame,
)

TRUTH_EVERY = 10          # ticks between P/robot/truth messages (50 Hz)
STATUS_EVERY = 50         # ticks between P/robot/status messages (10 Hz)
COMMAND_WAIT_S = 0.0003  # s into a period to wait for the command answering the previous frame
RESYNC_LAG = 0.5          # periods behind schedule after which the schedule restarts from now (counted)


class TickStats(RollingWindow):
    """Rolling timings of the last ``size`` periods (ms): ``work`` (step + publish), ``jitter``
    (period start lateness)."""

    def __init__(self, size: int = 5000):
        super().__init__(size, ("work", "jitter"))

    def summary(self) -> dict:
        w, j = self.window()
        if w.size == 0:
            return {"work_ms_p50": None, "work_ms_p99": None, "jitter_ms_p99": None}
        return {"work_ms_p50": float(np.median(w)), "work_ms_p99": float(np.percentile(w, 99)),
                "jitter_ms_p99": float(np.percentile(j, 99))}


def make_simulation(robot, scenario=None):
    """A :class:`sim.Simulation` with the scenario's world and model error, at the scenario's initial
    posture (``server.runner.initial_posture``: ``initial.joints`` applied, soles on the floor, as
    the lockstep runner starts), or at ``q_default`` without a scenario."""
    from seiko_teleop.sim import Simulation

    if scenario is None:
        return Simulation(robot)
    from seiko_teleop.server.runner import initial_posture

    sim = Simulation(robot, world=list(scenario.world), model_error=scenario.model_error)
    sim.reset(initial_posture(robot, scenario))
    return sim


class RobotNode:
    """The simulated robot on the bus. ``run(stop)`` loops until the ``threading.Event`` is set."""

    expert = True       # False (--no-expert): a disturbance request is refused

    def __init__(self, bus: Bus, robot, scenario=None, *, stale_after: float = LINK_TIMEOUT_S,
                 command_wait: float = COMMAND_WAIT_S):
        self.bus, self.robot, self.scenario = bus, robot, scenario
        self.keys = bus.keys
        self.dt = robot.dt
        self.stale_after, self.command_wait = stale_after, command_wait
        self.layout = SensorLayout.from_robot(robot)
        self.sensor_frame = FrameWriter(SENSOR_MAGIC, self.layout.values)
        self.sim = make_simulation(robot, scenario)
        self.epoch = random.randrange(1, 2**31)
        self.seq = 0
        self._ops: deque = deque()
        self.stats = TickStats()
        self.deadline_misses = self.late_commands = self.commands_received = self.resyncs = 0
        self.ticks = 0
        self.last_command_time = None       # time.monotonic() of the newest accepted command
        self.last_command_seq = -1
        self.holding = True
        self.fell = False                   # from the last truth message (50 Hz)
        self._restart = False
        s = bus.session
        self.pub_sensors = bus.frame_publisher(self.keys.robot_sensors)
        self.pub_truth = bus.json_publisher(self.keys.robot_truth)
        self.pub_status = bus.json_publisher(self.keys.robot_status)
        self.commands, self._command_count = Latest(), 0          # callback → latest command frame (bytes)
        self.sub_commands = s.declare_subscriber(self.keys.robot_commands,
                                                 lambda smp: self.commands.put(smp.payload.to_bytes()))
        self._model, self._meshes = model_description(robot), mesh_files(robot)
        self._servers = [serve_queries(s, self.keys.robot_info, lambda q: self.info(), "robot info"),
                         serve_queries(s, self.keys.robot_mesh, self._mesh,
                                       "robot meshes"),
                         serve_queries(s, self.keys.robot_world, lambda q: self.world(), "robot world"),
                         serve_queries(s, self.keys.robot_request, self._request, "robot request")]

    # --- descriptions ---------------------------------------------------------------------
    def info(self) -> dict:
        return robot_description(self.robot, self.layout, self.epoch,
                                 self.scenario.name if self.scenario is not None else None, self._model)

    def _mesh(self, query) -> bytes | dict:
        try:
            return mesh_reply(self._meshes, query_json(query))
        except ValueError as exc:
            return error_reply("", f"not JSON: {exc}")

    def world(self) -> dict:
        return world_message(self.scenario.world if self.scenario is not None else [])

    def status(self) -> dict:
        age = None if self.last_command_time is None else time.monotonic() - self.last_command_time
        gt = self.sim.ground_truth()
        return {"protocol": PROTOCOL, "state": "holding" if self.holding else "running", "time": self.sim.time,
                "epoch": self.epoch, "seq": self.seq, "command_age_s": age, "ticks": self.ticks,
                "deadline_misses": self.deadline_misses, "late_commands": self.late_commands,
                "commands_received": self.commands_received, "resyncs": self.resyncs, "fell": gt.fell,
                **self.stats.summary()}

    # --- requests (queryable thread): validated here, executed by the loop between ticks ---
    def _request(self, query) -> dict:
        obj, refusal = query_object(query, "type", "with a 'type' (disturbance, reset)")
        if refusal is not None:
            return refusal
        if not protocol_ok(obj.get("protocol", PROTOCOL)):
            return error_reply("protocol", f"this node speaks protocol {PROTOCOL}, got {obj.get('protocol')!r}")
        kind = obj.get("type")
        body = {k: v for k, v in obj.items() if k not in ("type", "protocol")}
        if kind == "disturbance" and not self.expert:
            return error_reply("disturbance", "disturbance is an expert command, turned off on this service "
                                              "(--no-expert)", "refused", command=kind)
        if kind == "disturbance":
            from pydantic import ValidationError

            from seiko_teleop.sim.spec import Disturbance
            try:
                d = Disturbance.model_validate(body)
                self.sim.resolve_body(d.body)
                bounds = check_bounds("disturbance", d, self._bounds(), {})     # the control node's rules too
                if bounds:
                    return error_reply(bounds[0][0], bounds[0][1], command=kind)
            except ValidationError as exc:
                err = first_error(exc, ("disturbance",))          # disturbance.force[1], as in the docs
                return error_reply(err.field, err.message, command=kind)
            except ValueError as exc:
                return error_reply("disturbance.body", str(exc), command=kind)
            return self._run_op(lambda: self.sim.apply_disturbance(d), kind, {"body": d.body})
        if kind == "reset":
            from seiko_teleop.server.scenario import ScenarioError, list_scenarios, load_scenario
            extra = sorted(set(body) - {"scenario"})
            if extra:
                return error_reply(f"reset.{extra[0]}", "unknown key", command=kind)
            scenario = body.get("scenario")
            if scenario is None:                                # absent or null: the current scenario again
                scenario = self.scenario
            elif not isinstance(scenario, str):
                return error_reply("reset.scenario", f"a shipped scenario name or null is required, got "
                                                     f"{type(scenario).__name__}", command=kind)
            elif scenario not in {s.name for s in list_scenarios()}:   # a bus client names no file path
                return error_reply("reset.scenario", f"unknown shipped scenario {scenario!r}", command=kind,
                                   kind="not_found")
            try:
                if isinstance(scenario, str):
                    scenario = load_scenario(scenario)
                sim = make_simulation(self.robot, scenario)     # built here, swapped in by the loop
            except ScenarioError as exc:
                return error_reply("reset.scenario", str(exc), command=kind)

            def swap():
                self.sim, self.scenario = sim, scenario
                self.epoch = (self.epoch % (2**31 - 1)) + 1
                self.seq, self._restart, self.fell = 0, True, False
                self.last_command_time, self.last_command_seq = None, -1
            return self._run_op(swap, kind, {"scenario": getattr(scenario, "name", None)})
        return error_reply("type", f"unknown request {kind!r}; one of: disturbance, reset", command=kind)

    def _bounds(self):
        if getattr(self, "_command_bounds", None) is None:
            self._command_bounds = CommandBounds.from_robot(self.robot)
        return self._command_bounds

    def _run_op(self, fn, kind: str, result: dict, timeout: float = 2.0) -> dict:
        done, box = threading.Event(), {}
        self._ops.append((fn, done, box))
        if not done.wait(timeout):
            return error_reply("", "the robot loop did not run the request in time", "unavailable", kind)
        if "error" in box:
            return error_reply("", box["error"], "invalid", kind)
        return ok_reply(kind, {**result, "epoch": self.epoch})

    def _run_ops(self) -> None:
        while self._ops:
            fn, done, box = self._ops.popleft()
            try:
                fn()
            except Exception as exc:  # noqa: BLE001 - reported to the requester
                box["error"] = f"{type(exc).__name__}: {exc}"
            done.set()

    # --- the loop -------------------------------------------------------------------------
    def _take_command(self, now: float, deadline: float) -> None:
        """Apply the newest command of this epoch, waiting until ``deadline`` (``perf_counter`` s) for
        the one answering the last frame published. Not getting that one in time is a *late command*
        (the step uses the newest command there is, one period older)."""
        wanted = self.seq - 1
        if self.holding:
            deadline = 0.0
        got = False
        while True:
            count = self.commands.count
            if count != self._command_count:
                self._command_count = count
                try:
                    frame = read_frame(self.commands.peek(), COMMAND_MAGIC, self.robot.n)
                except FrameError:
                    frame = None
                if frame is not None and frame.epoch == self.epoch and np.all(np.isfinite(frame.values)):
                    self.sim.set_joint_commands(frame.values)
                    self.last_command_time, self.commands_received = now, self.commands_received + 1
                    self.last_command_seq = frame.seq
                    got = frame.seq == wanted
            remaining = deadline - time.perf_counter()
            if got or remaining <= 0 or self.commands.wait_newer(count, remaining) is None:
                break
        if not got and not self.holding:
            self.late_commands += 1
        holding = self.last_command_time is None or now - self.last_command_time > self.stale_after
        if holding != self.holding:
            self.holding = holding
            Bus.put_json(self.pub_status, self.status())

    def _publish_sensors(self) -> None:
        r = self.sim.read_sensors()
        v, sl = self.sensor_frame.values, self.layout.slices
        v[sl["joint_positions"]] = r.joint_positions
        v[sl["joint_velocities"]] = r.joint_velocities
        v[sl["joint_torques"]] = r.joint_torques
        for name, _ in self.layout.effectors:
            v[sl[f"wrench.{name}"]] = r.wrenches[name]
        v[sl["imu_quaternion"]] = r.imu_quaternion
        v[sl["imu_angular_velocity"]] = r.imu_angular_velocity
        flags = (FLAG_HOLDING if self.holding else 0) | (FLAG_FELL if self.fell else 0)
        self.pub_sensors.put(self.sensor_frame.pack(self.seq, self.epoch, flags, r.time))
        self.seq += 1

    def truth(self) -> dict:
        gt = self.sim.ground_truth()
        self.fell = gt.fell
        return {"protocol": PROTOCOL, "time": gt.time, "epoch": self.epoch,
                "base_position": floats(gt.base_position), "base_quaternion": floats(gt.base_quaternion),
                "com": floats(gt.com), "fell": gt.fell, "fall_time": gt.fall_time, "fall_reason": gt.fall_reason,
                "min_base_height": gt.min_base_height, "q": floats(self.sim.q_pinocchio())}

    def run(self, stop: threading.Event, duration: float | None = None) -> dict:
        """Step in real time until ``stop`` is set (or ``duration`` wall seconds); returns the status.

        Period ``k`` starts at ``t0 + k·dt``: take the newest command (waiting up to
        ``command_wait`` s for the one answering frame ``k − 1``), step, publish frame ``k``, sleep."""
        dt, clock = self.dt, time.perf_counter
        t0 = clock()
        end = None if duration is None else t0 + duration
        k = 0
        Bus.put_json(self.pub_status, self.status())
        gc.freeze()            # a full collection of the start-up objects costs 150 ms: exempt them
        while not stop.is_set() and (end is None or clock() < end):
            start = clock()
            if self._ops:
                self._run_ops()
                if self._restart:                 # a reset swapped the simulation: new schedule
                    gc.freeze()
                    self._restart, t0, k, start = False, clock(), 0, clock()
                    self.holding = True
            period = t0 + k * dt
            self._take_command(time.monotonic(), start + self.command_wait)
            t_step = clock()
            self.sim.step()
            self._publish_sensors()
            self.ticks += 1
            if self.ticks % TRUTH_EVERY == 0:
                Bus.put_json(self.pub_truth, self.truth())
            if self.ticks % STATUS_EVERY == 0:
                Bus.put_json(self.pub_status, self.status())
            done = clock()
            deadline = period + dt
            self.stats.add((done - t_step) * 1e3, (start - period) * 1e3)
            if done > deadline:
                self.deadline_misses += 1
            k += 1
            if done - deadline > RESYNC_LAG * dt:        # behind: restart the schedule, never catch up
                self.resyncs += 1                        # (periods stepped back to back would outrun
                t0, k = clock(), 0                       # the control loop; the simulation pauses instead)
                continue
            pause = t0 + k * dt - clock()
            if pause > 0:
                time.sleep(pause)
        return self.status()

    def close(self) -> None:
        """Close the bus and join the queryable threads."""
        self.bus.close()
        for th in self._servers:
            th.join(1.0)
