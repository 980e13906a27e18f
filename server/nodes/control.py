"""The control node: ``ControlPipeline.tick`` on every sensor frame of the robot node, on the bus.

Threads (the GIL is shared, so each one stays short):

- **loop**: blocks on ``P/robot/sensors`` (``RingChannel(1)``: a late tick skips to the newest
  frame), applies the due scenario events, calls ``ControlPipeline.tick`` (the step code of the
  lockstep runner, unchanged) and publishes the command frame answering that sensor frame;
- **publisher**: every 10 ms checks the robot link (no frame for 50 ms → ``robot_link: lost``, no
  command is sent because nothing is ticked, and an event); every 20 ms, and right after an accepted
  command, publishes ``P/control/state`` — the 50 Hz ones built just after a tick has sent its
  command, in the idle rest of the period (≈ 0.3 ms of JSON work that holds the GIL); flushes
  ``P/control/events``;
- **commands**: answers ``P/control/command`` (validate, apply under the lock, reply);
- **forwarder**: sends scenario disturbances to the robot node without blocking the loop.

Start: the pipeline starts at the scenario's initial posture (``server.runner.initial_posture``, the
robot node's too) with its initial contacts, until the first sensor frame.

Recovery: a sensor frame with a new ``epoch`` (the robot restarted or was reset) re-initialises the
pipeline from that frame — measured joints, IMU orientation, the base placed so the initial support
contacts are centred on the origin at z = 0 (``controller.robot.place_on_floor``) — with the
scenario's initial contacts, and restarts the scenario timeline. The same epoch coming back after a
loss resumes where it stopped (the robot held the last command meanwhile).

Failures: a (re)initialisation that raises (a zero IMU quaternion, a posture the contacts cannot
hold) is an ``ERROR`` event and ``robot_link: lost`` with the reason — nothing is commanded — and is
tried again on the next frame; a tick that raises is an ``ERROR`` event and is skipped (no command
for that frame: the robot holds the last one). Both are counted (``tick_errors``,
``init_failures`` in ``P/control/stats`` and the state's ``solver``); a run of failures sends at
most one event per second. The loop thread never ends on an exception, nor does the state publisher
(a state message that cannot be built is an ``ERROR`` event, counted in ``publish_errors``).
"""

from __future__ import annotations

import gc
import queue
import threading
import time
from collections import deque

import numpy as np
import zenoh

from controller.errors import CommandError, SensorError
from controller.estimation import Measurements, check_measurements
from controller.pipeline import ControlPipeline
from controller.robot import place_on_floor
from server.bus import Bus, Latest, query_json, serve_queries
from server.nodes.commands import (
    LIVE_MODES,
    CommandRejected,
    ModeSwitch,
    RobotPlant,
    as_event,
    check_rules,
    describe,
    parse_command,
)
from server.nodes.state import STATS_WINDOW, Timing, message, snapshot
from server.pipeline import CommandDispatcher
from server.protocol import (
    COMMAND_MAGIC,
    FLAG_FELL,
    LINK_TIMEOUT_S,
    PROTOCOL,
    SENSOR_MAGIC,
    STATE_RATE_HZ,
    FrameError,
    FrameWriter,
    SensorLayout,
    error_reply,
    ok_reply,
    read_frame,
)
from server.runner import initial_posture
from server.scenario import RobotInfo, Scenario, ScenarioError, list_scenarios, load_scenario

ERROR_EVENT_EVERY_S = 1.0     # s, at most one ERROR event per second for a run of failing ticks or initialisations


class ControlNode:
    """Estimation, retargeting and controller on the bus. ``run(stop)`` until the event is set."""

    def __init__(self, bus: Bus, robot, *, mode: str = "seiko", scenario: Scenario | None = None,
                 link_timeout: float = LINK_TIMEOUT_S):
        if mode not in LIVE_MODES:
            raise ValueError(f"mode: {mode!r} is not one of {', '.join(LIVE_MODES)}")
        self.bus, self.robot, self.keys = bus, robot, bus.keys
        self.info = RobotInfo.from_robot(robot)
        self.scenario = scenario or Scenario(name="live", duration=1e9)
        self.link_timeout = link_timeout
        self.pipeline = ControlPipeline(robot, mode)
        self._reset_pipeline(initial_posture(robot, self.scenario))
        self.retargeting_ms = 0.0
        step = self.pipeline.retargeter.step

        def timed_step(admittance=None):              # time the retargeting inside tick()
            t0 = time.perf_counter()
            report = step(admittance)
            self.retargeting_ms = (time.perf_counter() - t0) * 1e3
            return report
        self.pipeline.retargeter.step = timed_step
        self.lock = threading.RLock()
        self.layout = SensorLayout.from_robot(robot)
        self.frame = FrameWriter(COMMAND_MAGIC, robot.n)
        sl = self.layout.slices
        self._sl_q, self._sl_tau = sl["joint_positions"], sl["joint_torques"]
        self._sl_w = {n: sl[f"wrench.{n}"] for n in robot.effectors}
        self._sl_imu, self._sl_gyro = sl["imu_quaternion"], sl["imu_angular_velocity"]
        self.m = Measurements(0.0, np.zeros(robot.n), np.zeros(robot.n),
                              {n: np.zeros(e.size) for n, e in robot.effectors.items()}, np.zeros(4), np.zeros(3))
        self.timing = Timing(robot.dt)
        self.epoch = None
        self.link, self.link_reason = "lost", "no sensor frame yet"
        self.last_frame = -1e9                      # time.monotonic() of the last frame
        self.sensor_time = None
        self.ticks = 0                              # since the last (re)initialisation
        self.t_init = 0.0                           # robot time (s) of the (re)initialisation
        self.fell = False
        self.report = None
        self.fault = False
        self.tick_errors = self.init_failures = 0      # ticks skipped on an exception; failed (re)initialisations
        self.publish_errors = 0                         # state messages that could not be built or sent
        self._failing, self._failed_at = False, 0.0
        self._init_failed_epoch, self._init_failed_at = None, 0.0
        self.outbox: queue.Queue = queue.Queue()
        self.events: deque = deque(maxlen=200)
        self.wake = threading.Event()
        self.ticked = threading.Event()             # set after each tick's command is out
        self.robot_status, self.recorder_status = Latest(), Latest()
        self._phases = {}
        self._new_dispatcher()
        s = bus.session
        self.sub = s.declare_subscriber(self.keys.robot_sensors, zenoh.handlers.RingChannel(1))
        self.pub_cmd = bus.frame_publisher(self.keys.robot_commands)
        self.pub_state = bus.json_publisher(self.keys.control_state)
        self.pub_events = bus.json_publisher(self.keys.control_events)
        self._subs = [s.declare_subscriber(self.keys.robot_status, lambda smp: self.robot_status.put(
                          smp.payload.to_bytes())),
                      s.declare_subscriber(self.keys.recorder_status, lambda smp: self.recorder_status.put(
                          smp.payload.to_bytes()))]
        self._servers = [serve_queries(s, self.keys.control_command, self._command, "control commands"),
                         serve_queries(s, f"{self.keys.prefix}/control/stats", self._stats_query, "stats")]

    # --- (re)initialisation ---------------------------------------------------------------------
    def _new_dispatcher(self) -> None:
        self.dispatcher = CommandDispatcher(self.scenario, self.pipeline.retargeter, ModeSwitch(self), RobotPlant(self))
        self._phases = {n: s.phase for n, s in self.pipeline.retargeter.contacts.items()}

    def _reset_pipeline(self, q: np.ndarray) -> None:
        """The pipeline at posture ``q`` (nq) with the scenario's initial contacts and normals."""
        init = self.scenario.initial
        self.pipeline.reset(q, list(init.contacts), {k: np.asarray(v, float) for k, v in init.normals.items()})

    def _initialise(self, epoch: int) -> bool:
        """Restart the pipeline from the measured posture of the current frame (``self.m``).

        Returns False when that fails (e.g. a zero IMU quaternion, a posture the contacts cannot
        hold): an ``ERROR`` event, ``robot_link`` lost with the reason (nothing is commanded), and
        :attr:`epoch` left unchanged so that the next frame tries again."""
        init, robot = self.scenario.initial, self.robot
        try:
            q = np.concatenate([np.zeros(3), self.m.imu_quaternion, self.m.joint_positions])
            feet = [robot.frame_ids[n] for n in init.contacts if robot.effectors[n].kind == "plane"]
            self._reset_pipeline(place_on_floor(robot.model, q, feet))
            self._new_dispatcher()
        except Exception as exc:  # noqa: BLE001 - reported, retried at the next frame
            self.init_failures += 1
            reason = f"control initialisation for robot epoch {epoch} failed: {type(exc).__name__}: {exc}"
            self.link, self.link_reason = "lost", reason
            now = time.monotonic()
            if epoch != self._init_failed_epoch or now - self._init_failed_at > ERROR_EVENT_EVERY_S:
                self._event("ERROR", f"{reason}; not commanding, retrying at the next frame "
                                     f"({self.init_failures} failed so far)")
                self._init_failed_epoch, self._init_failed_at = epoch, now
            return False
        self.epoch, self.ticks, self.fell, self.fault = epoch, 0, False, False
        self._init_failed_epoch = None
        self.t_init = self.m.time
        self._event("INFO", f"robot epoch {epoch}: control (re)initialised from the measured posture "
                            f"({self.pipeline.mode}, scenario {self.scenario.name})")
        gc.freeze()            # long-lived objects out of the collector's way (a full pass is ~150 ms)
        return True

    def control_time(self) -> float:
        """s of robot time since the pipeline's (re)initialisation: the scenario timeline's clock."""
        return 0.0 if self.sensor_time is None else self.sensor_time - self.t_init

    # --- the loop -------------------------------------------------------------------------------
    def _loop(self) -> None:
        while True:
            try:
                sample = self.sub.recv()
            except zenoh.ZError:
                return                                   # session closed: stop
            t_in = time.perf_counter()
            try:
                frame = read_frame(sample.payload.to_bytes(), SENSOR_MAGIC, self.layout.values)
            except FrameError as exc:
                self._event("WARN", f"bad sensor frame ignored: {exc}")
                continue
            with self.lock:
                try:
                    self._tick(frame, t_in)
                except Exception as exc:  # noqa: BLE001 - the last line of defence: skip this tick
                    self._tick_failed(frame, exc)
                    continue
                if self._failing:
                    self._failing = False
                    self._event("INFO", f"control ticks recovered ({self.tick_errors} skipped so far)")

    def _tick_failed(self, frame, exc: Exception) -> None:
        """A tick that raised: skipped (no command for this frame: the robot holds the last one),
        counted (``tick_errors``) and reported as an ``ERROR`` event — the first of a run of failures,
        then at most one per :data:`ERROR_EVENT_EVERY_S`."""
        self.tick_errors += 1
        now = time.monotonic()
        if not self._failing or now - self._failed_at > ERROR_EVENT_EVERY_S:
            self._event("ERROR", f"control tick failed on sensor frame {frame.seq} (robot time {frame.time:.3f} s): "
                                 f"{type(exc).__name__}: {exc}; tick skipped, the robot holds the last command "
                                 f"({self.tick_errors} skipped so far)")
            self._failed_at = now
        self._failing = True

    def _tick(self, frame, t_in: float) -> None:
        m, v = self.m, frame.values
        m.time = frame.time
        np.copyto(m.joint_positions, v[self._sl_q])
        np.copyto(m.joint_torques, v[self._sl_tau])
        for name, sl in self._sl_w.items():
            np.copyto(m.wrenches[name], v[sl])
        np.copyto(m.imu_quaternion, v[self._sl_imu])
        np.copyto(m.imu_angular_velocity, v[self._sl_gyro])
        now = time.monotonic()
        self.last_frame, self.sensor_time = now, frame.time
        self.timing.arrivals.append(now)
        if frame.epoch != self.epoch and not self._initialise(frame.epoch):
            return                                       # not initialised: nothing to command
        if self.link != "ok":
            self.link, self.link_reason = "ok", None
            self._event("INFO", "robot link ok: sensor frames arriving, commanding")
        if frame.flags & FLAG_FELL and not self.fell:
            self.fell = True
            self._event("ERROR", f"the robot fell (robot time {frame.time:.3f} s)")
        t = self.control_time()
        for index, event in self.dispatcher.due(t):
            self._apply_event(t, index, event)
        self.dispatcher.renew_streams(t)
        t0 = time.perf_counter()
        theta, report = self.pipeline.tick(m)
        tick_ms = (time.perf_counter() - t0) * 1e3
        self.report = report
        if np.all(np.isfinite(theta)):
            self.frame.values[:] = theta
            try:
                self.pub_cmd.put(self.frame.pack(frame.seq, frame.epoch, 0, frame.time))
            except zenoh.ZError:
                return                                   # closing
        self.ticks += 1
        self.timing.add(tick_ms, (time.perf_counter() - t_in) * 1e3, self.retargeting_ms)
        self._watch(report)
        self.ticked.set()

    def _watch(self, report) -> None:
        failed = not (report.controller_ok and report.retargeting.ok)
        if failed and not self.fault:
            err = report.controller_error or report.retargeting.error
            self._event("ERROR", f"solver fault (holding the last safe command): {err}")
        elif self.fault and not failed:
            self._event("INFO", "solver recovered")
        self.fault = failed
        for name, s in self.pipeline.retargeter.contacts.items():
            if s.phase is not self._phases[name]:
                self._event("INFO", f"{name}: {self._phases[name].value} → {s.phase.value}")
                self._phases[name] = s.phase

    def _apply_event(self, t: float, index: int, event) -> None:
        try:
            self.dispatcher.apply(t, event)
            self._event("INFO", f"scenario events[{index}] at {event.at} s: {event.kind}")
        except CommandError as err:
            self._event("WARN", f"scenario events[{index}] rejected: {err}")

    # --- commands (queryable thread) -------------------------------------------------------------
    def _command(self, query) -> dict:
        try:
            obj = query_json(query)
        except ValueError as exc:
            return error_reply("", f"not JSON: {exc}")
        try:
            cmd = parse_command(obj)
            result = self.execute(cmd)
        except CommandRejected as exc:
            return error_reply(exc.field, exc.message, exc.kind, obj.get("type") if isinstance(obj, dict) else None)
        return ok_reply(cmd.type, result)

    def execute(self, cmd) -> dict:
        """Apply one validated command; raises :class:`CommandRejected`."""
        if cmd.type == "recording":
            return self._forward(self.keys.recorder_request, cmd, "recording", "no recorder node answered",
                                 timeout=10.0)
        if cmd.type == "reset":
            return self._reset(cmd)
        if self.link != "ok":
            raise CommandRejected("robot_link", f"lost ({self.link_reason}): the control node is not commanding",
                                  "unavailable")
        if cmd.type == "disturbance":
            return self._forward(self.keys.robot_request, cmd, "disturbance", "the robot node did not answer")
        with self.lock:
            enabled = {n for n, s in self.pipeline.retargeter.contacts.items() if s.in_contact}
            check_rules(cmd, self.info, enabled)
            try:
                self.dispatcher.apply(self.control_time(), as_event(cmd))
            except CommandError as err:
                raise CommandRejected(err.field, err.reason, "refused") from None
            self._event("INFO", f"command: {describe(cmd)}")
        self.wake.set()
        return {"time": self.sensor_time, "control_time": self.control_time()}

    def _forward(self, key: str, cmd, field: str, silence: str, timeout: float = 3.0,
                 payload: dict | None = None) -> dict:
        """Send ``payload`` (default: the command's JSON) as a query on ``key``; the reply's error
        becomes a :class:`CommandRejected`."""
        reply = self.bus.request(key, cmd.model_dump(mode="json") if payload is None else payload, timeout=timeout)
        if reply is None:
            raise CommandRejected(field, silence, "unavailable")
        if not reply.get("ok"):
            err = reply.get("error") or {}
            raise CommandRejected(err.get("field", field), err.get("message", "refused"), err.get("kind", "invalid"))
        self._event("INFO", f"command: {describe(cmd)}")
        return reply.get("result", {})

    def _reset(self, cmd) -> dict:
        """``reset`` with a shipped scenario, or with none (absent or null): the current scenario again,
        on this node and on the robot node (which gets no ``scenario`` key: its current one)."""
        scenario = self.scenario
        if cmd.scenario is not None:
            names = [s.name for s in list_scenarios()]
            if cmd.scenario not in names:
                raise CommandRejected("reset.scenario", f"unknown scenario {cmd.scenario!r}; shipped: "
                                                        f"{', '.join(names)}", "not_found")
            try:
                scenario = load_scenario(cmd.scenario)
            except ScenarioError as exc:
                raise CommandRejected("reset.scenario", str(exc)) from None
        result = self._forward(self.keys.robot_request, cmd, "reset", "the robot node did not answer", timeout=10.0,
                               payload=cmd.model_dump(mode="json", exclude_none=True))
        with self.lock:
            self.scenario = scenario
            if scenario.controller in LIVE_MODES:
                self.pipeline.set_mode(scenario.controller)
        return result

    # --- publishing (publisher thread) -----------------------------------------------------------
    def _event(self, level: str, text: str) -> None:
        self.events.append({"protocol": PROTOCOL, "time": self.sensor_time, "level": level, "text": text})
        self.wake.set()

    @staticmethod
    def _json(latest: Latest, max_age: float):
        import json

        raw = latest.peek()
        return json.loads(raw) if raw is not None and latest.age() < max_age else None

    def solver(self) -> dict:
        r, p = self.report, self.pipeline
        last = self.timing.summary(last=500)
        return {"retargeting": r.retargeting.status if r else None, "controller": r.controller_status if r else None,
                "faults": p.controller_faults + p.retargeter.faults, "controller_faults": p.controller_faults,
                "retargeting_faults": p.retargeter.faults,
                "last_error": (r.controller_error or r.retargeting.error) if r else None,
                "retargeting_ms": self.retargeting_ms, "tick_ms": float(self.timing.tick[(self.timing.n - 1) %
                                                                                          STATS_WINDOW]),
                "controller_ms": None, **{k: last.get(k) for k in ("tick_ms_p99", "loop_ms_p99", "tick_hz")},
                "deadline_misses": self.timing.misses, "ticks": self.timing.n, "tick_errors": self.tick_errors,
                "init_failures": self.init_failures}

    def state(self) -> dict:
        with self.lock:
            snap = snapshot(self.pipeline, self._measured(), self.m.joint_positions if self.epoch else None,
                            self.m.joint_torques if self.epoch else None, self.m.imu_quaternion if self.epoch else None)
            solver = self.solver()
            solver["controller_ms"] = max(0.0, solver["tick_ms"] - self.retargeting_ms)
            extra = {"time": self.sensor_time, "control_time": self.control_time(), "robot_link": self.link,
                     "robot_link_reason": self.link_reason, "epoch": self.epoch, "scenario": self.scenario.name,
                     "fell": self.fell}
        robot = self._json(self.robot_status, 1.0)
        extra["robot_state"] = robot.get("state") if robot else None
        extra["recording"] = self._json(self.recorder_status, 3.0)
        return message(snap, solver=solver, **extra)

    def _measured(self):
        if self.epoch is None:
            return None
        p = self.pipeline
        rotations = {n: s.rotation for n, s in p.retargeter.contacts.items()}
        if p.mode not in ("seiko", "admittance"):        # the estimator only runs in closed loop
            try:                                         # a rejected frame is not shown either
                check_measurements(self.m, self.robot)
                p.estimator.update_read(self.m, rotations)
            except SensorError:
                pass
        return p.estimator.read

    def stats(self, last: int | None = None) -> dict:
        """``P/control/stats[?last=N]``: timing over the last N ticks (default 60 s of them, ms) and counters."""
        with self.lock:
            return {"protocol": PROTOCOL, **self.timing.summary(last), "link": self.link, "epoch": self.epoch,
                    "tick_errors": self.tick_errors, "init_failures": self.init_failures,
                    "publish_errors": self.publish_errors}

    def _stats_query(self, query) -> dict:
        """``?last=N``: N an integer ≥ 1 (ticks), capped to the window (``STATS_WINDOW``); anything
        else is refused with an error naming ``last``. No ``last``: the whole window."""
        raw = query.parameters.get("last")
        if raw is None:
            return self.stats()
        try:
            last = int(raw)
        except ValueError:
            return error_reply("last", f"an integer number of ticks ≥ 1 is required, got {raw!r}")
        if last < 1:
            return error_reply("last", f"an integer number of ticks ≥ 1 is required, got {last}")
        return self.stats(min(last, STATS_WINDOW))

    def _publisher(self, stop: threading.Event) -> None:
        period, next_state = 1.0 / STATE_RATE_HZ, time.monotonic()
        while not stop.is_set():
            woke = self.wake.wait(max(0.0, min(0.01, next_state - time.monotonic())))
            self.wake.clear()
            now = time.monotonic()
            if self.link == "ok" and now - self.last_frame > self.link_timeout:
                with self.lock:
                    if now - self.last_frame > self.link_timeout:
                        self.link = "lost"
                        self.link_reason = f"no sensor frame for {1e3 * (now - self.last_frame):.0f} ms"
                        self._event("ERROR", f"robot link lost: {self.link_reason}; stopped commanding")
                woke = True
            try:
                while self.events:
                    Bus.put_json(self.pub_events, self.events.popleft())
                if woke or now >= next_state:
                    if now >= next_state:                # a fixed 50 Hz grid, extra messages on wake-ups
                        next_state = max(next_state + period, now - period)
                        if not woke:                     # (those go out at once: they answer a command)
                            self._after_tick()
                    Bus.put_json(self.pub_state, self.state())
            except zenoh.ZError:
                return
            except Exception as exc:  # noqa: BLE001 - one bad state message must not end the publisher
                self.publish_errors += 1
                if self.publish_errors == 1 or self.publish_errors % 1000 == 0:
                    self._event("ERROR", f"state not published: {type(exc).__name__}: {exc} "
                                         f"({self.publish_errors} so far)")

    def _after_tick(self) -> None:
        """Wait (≤ 2 periods) for the loop to send its next command: the state is then built and
        encoded in the idle rest of the period, not while the loop needs the GIL for a tick."""
        if self.link == "ok":
            self.ticked.clear()
            self.ticked.wait(2 * self.robot.dt)

    def _forwarder(self, stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                obj = self.outbox.get(timeout=0.2)
            except queue.Empty:
                continue
            reply = self.bus.request(self.keys.robot_request, obj, timeout=2.0)
            if not (reply and reply.get("ok")):
                self._event("WARN", f"scenario {obj['type']} not applied by the robot: {reply}")

    def run(self, stop: threading.Event) -> None:
        """Run until ``stop`` is set, then close the bus (which ends the loop's ``recv``) and join."""
        threads = [threading.Thread(target=self._loop, name="control loop", daemon=True),
                   threading.Thread(target=self._publisher, args=(stop,), name="state", daemon=True),
                   threading.Thread(target=self._forwarder, args=(stop,), name="forwarder", daemon=True)]
        gc.freeze()
        for th in threads:
            th.start()
        while not stop.wait(0.2):
            pass
        for th in threads[1:]:
            th.join(1.0)
        self.bus.close()
        for th in threads[:1] + self._servers:
            th.join(1.0)
