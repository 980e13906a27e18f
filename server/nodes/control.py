"""The control node: a :class:`server.session.ControlSession` ticked on every sensor frame of the
robot node, on the bus.

Threads (the GIL is shared, so each one stays short):

- **loop** (this module): blocks on ``P/robot/sensors`` (``RingChannel(1)``: a late tick skips to
  the newest frame), applies the due scenario events, steps the session (the tick of the lockstep
  runner) and publishes the command frame answering that sensor frame;
- **publisher** (:mod:`server.nodes.control_publisher`): the robot-link watch, ``P/control/state``
  and ``P/control/events``;
- **commands** (:mod:`server.nodes.control_commands`): answers ``P/control/command`` (validate
  once, apply under the lock, reply) and ``P/control/stats``;
- **forwarder**: sends scenario disturbances to the robot node without blocking the loop.

Start: the pipeline starts at the scenario's initial posture (``server.runner.initial_posture``, the
robot node's too) with its initial contacts, until the first sensor frame.

Recovery: a sensor frame with a new ``epoch`` (the robot restarted or was reset) re-initialises the
pipeline from that frame — measured joints, IMU orientation, the base placed so the initial support
contacts are centred on the origin at z = 0 (``controller.robot.place_on_floor``) — with the
scenario's initial contacts, and restarts the scenario timeline. The same epoch coming back after a
loss resumes where it stopped (the robot held the last command meanwhile).

A new epoch is taken only when it is one the robot can have started (issue 15, item 6: a foreign
publisher's frame with a new epoch re-initialised control and wiped the operator's contacts and
targets): the first epoch, an epoch announced by a ``reset`` this node forwarded (from the request
until its reply names the epoch), or any epoch once the current one's frames have stopped for
:data:`EPOCH_QUIET_S` (the robot node restarted). Otherwise the frame is ignored before anything of
it is read, counted (``foreign_frames``) and reported as a ``WARN`` event, at most one per second.
A robot reset by another client than this node is taken :data:`EPOCH_QUIET_S` late (the robot
holds meanwhile). The bus itself is trusted (loopback by default; across machines, Zenoh's TLS and
access control, docs/protocol.md).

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

from seiko_teleop.controller.estimation import Measurements
from seiko_teleop.controller.robot import place_on_floor
from seiko_teleop.server.bus import Bus, Latest, serve_queries
from seiko_teleop.server.descriptions import control_info
from seiko_teleop.server.nodes.commands import LIVE_MODES, QueuedDisturbances
from seiko_teleop.server.nodes.control_commands import CommandService
from seiko_teleop.server.nodes.control_publisher import StatePublisher
from seiko_teleop.server.nodes.control_session import SessionStreamer
from seiko_teleop.server.nodes.fair_lock import FairLock
from seiko_teleop.server.nodes.state import Timing
from seiko_teleop.server.protocol import (
    COMMAND_MAGIC,
    FLAG_FELL,
    LINK_TIMEOUT_S,
    SENSOR_MAGIC,
    FrameError,
    FrameWriter,
    SensorLayout,
    read_frame,
)
from seiko_teleop.server.runner import initial_posture
from seiko_teleop.server.scenario import Scenario
from seiko_teleop.server.session import ControlSession

ERROR_EVENT_EVERY_S = 1.0     # s, at most one ERROR event per second for a run of failing ticks or initialisations
EPOCH_QUIET_S = 0.25          # s without a frame of the current epoch before another epoch may take over


class ControlNode(CommandService, StatePublisher, SessionStreamer):
    """Estimation, retargeting and controller on the bus. ``run(stop)`` until the event is set."""

    def __init__(self, bus: Bus, robot, *, mode: str = "seiko", scenario: Scenario | None = None,
                 link_timeout: float = LINK_TIMEOUT_S):
        if mode not in LIVE_MODES:
            raise ValueError(f"mode: {mode!r} is not one of {', '.join(LIVE_MODES)}")
        self.bus, self.robot, self.keys = bus, robot, bus.keys
        self.scenario = scenario or Scenario(name="live", duration=1e9)
        self.link_timeout = link_timeout
        self.outbox: queue.Queue = queue.Queue()
        self.events: deque = deque(maxlen=200)
        self.wake = threading.Event()
        self.session = ControlSession(robot, mode, self.scenario, plant=QueuedDisturbances(self.outbox),
                                      log=lambda level, text, t: self._event(level, text))
        self.session.keep_phase_changes = False
        self.info = self.session.info
        self.pipeline = self.session.pipeline.control    # controller.pipeline.ControlPipeline
        self.session.reset(initial_posture(robot, self.scenario))
        self.lock = FairLock()                      # commands and the state publisher are not starved by the loop
        self.pending, self._pending_lock = {}, threading.Lock()   # coalesced moves (control_commands.py)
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
        self.last_frame = -1e9                      # time.monotonic() of the last frame taken
        self.foreign_frames = 0                     # frames of an epoch the robot cannot have started, ignored
        self._foreign_warned = -1e9
        self.expected_epoch, self.expect_reset_until = None, -1e9   # a reset forwarded by this node
        self.sensor_time = None
        self.ticks = 0                              # since the last (re)initialisation
        self.t_init = 0.0                           # robot time (s) of the (re)initialisation
        self.fell = False
        self.tick_errors = self.init_failures = 0      # ticks skipped on an exception; failed (re)initialisations
        self.publish_errors = 0                         # state messages that could not be built or sent
        self._failing, self._failed_at = False, 0.0
        self._init_failed_epoch, self._init_failed_at = None, 0.0
        self.ticked = threading.Event()             # set after each tick's command is out
        self.robot_status, self.recorder_status = Latest(), Latest()
        self.control_info = control_info(robot)     # the P/control/info reply
        s = bus.session
        self.sub = s.declare_subscriber(self.keys.robot_sensors, zenoh.handlers.RingChannel(1))
        self.pub_cmd = bus.frame_publisher(self.keys.robot_commands)
        self.pub_state = bus.json_publisher(self.keys.control_state)
        self.pub_events = bus.json_publisher(self.keys.control_events)
        self.pub_session = bus.json_publisher(self.keys.control_session)
        self._init_session_stream()
        self._subs = [s.declare_subscriber(self.keys.robot_status, lambda smp: self.robot_status.put(
                          smp.payload.to_bytes())),
                      s.declare_subscriber(self.keys.recorder_status, lambda smp: self.recorder_status.put(
                          smp.payload.to_bytes()))]
        self._servers = [serve_queries(s, self.keys.control_command, self._command, "control commands"),
                         serve_queries(s, f"{self.keys.prefix}/control/stats", self._stats_query, "stats"),
                         serve_queries(s, self.keys.control_info, lambda q: self.control_info, "control info"),
                         serve_queries(s, self.keys.control_session_log, self.session_log_query, "session log")]

    # --- (re)initialisation ---------------------------------------------------------------------
    def _initialise(self, epoch: int) -> bool:
        """Restart the pipeline from the measured posture of the current frame (``self.m``).

        Returns False when that fails (e.g. a zero IMU quaternion, a posture the contacts cannot
        hold): an ``ERROR`` event, ``robot_link`` lost with the reason (nothing is commanded), and
        :attr:`epoch` left unchanged so that the next frame tries again."""
        init, robot = self.scenario.initial, self.robot
        try:
            q = np.concatenate([np.zeros(3), self.m.imu_quaternion, self.m.joint_positions])
            feet = [robot.frame_ids[n] for n in init.contacts if robot.effectors[n].kind == "plane"]
            self.session.reset(place_on_floor(robot.model, q, feet), self.scenario)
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
        self.epoch, self.ticks, self.fell = epoch, 0, False
        self._init_failed_epoch = None
        self.expected_epoch, self.expect_reset_until = None, -1e9
        self.t_init = self.m.time
        self._new_session(epoch)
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

    def _takes_epoch(self, epoch: int, now: float) -> bool:
        """Whether a frame of ``epoch`` (not the current one) may re-initialise control (module docstring)."""
        if self.epoch is None or epoch in (self.expected_epoch, self._init_failed_epoch) \
                or now < self.expect_reset_until:
            return True                     # (an epoch taken whose initialisation failed is retried)
        if now - self.last_frame >= EPOCH_QUIET_S:
            return True
        self.foreign_frames += 1
        if now - self._foreign_warned > ERROR_EVENT_EVERY_S:
            self._foreign_warned = now
            self._event("WARN", f"sensor frame of epoch {epoch} ignored: frames of the current epoch {self.epoch} "
                                f"arrived {1e3 * (now - self.last_frame):.0f} ms ago and no reset was asked "
                                f"(another publisher on {self.keys.robot_sensors}?); "
                                f"{self.foreign_frames} ignored so far")
        return False

    def _tick(self, frame, t_in: float) -> None:
        now = time.monotonic()
        if frame.epoch != self.epoch and not self._takes_epoch(frame.epoch, now):
            return
        m, v = self.m, frame.values
        m.time = frame.time
        np.copyto(m.joint_positions, v[self._sl_q])
        np.copyto(m.joint_torques, v[self._sl_tau])
        for name, sl in self._sl_w.items():
            np.copyto(m.wrenches[name], v[sl])
        np.copyto(m.imu_quaternion, v[self._sl_imu])
        np.copyto(m.imu_angular_velocity, v[self._sl_gyro])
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
        self.session.apply_due(t)
        self.apply_pending(t)                            # queued moves, newest per effector
        out = self.session.step(m, t)
        theta = out.q_command
        if np.all(np.isfinite(theta)):
            self.frame.values[:] = theta
            try:
                self.pub_cmd.put(self.frame.pack(frame.seq, frame.epoch, 0, frame.time))
            except zenoh.ZError:
                return                                   # closing
        self.ticks += 1
        self.timing.add(out.tick_ms, (time.perf_counter() - t_in) * 1e3, out.retargeting_ms)
        self.ticked.set()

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
