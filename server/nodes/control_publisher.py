"""The control node's publisher thread: ``P/control/state`` (50 Hz and after every accepted command),
``P/control/events``, ``P/control/session`` (server/nodes/control_session.py), the robot-link watch,
and the forwarder of scenario disturbances.

- every 10 ms the robot link is checked (no frame for ``link_timeout`` → ``robot_link: lost``, an
  ``ERROR`` event; nothing is commanded because nothing is ticked);
- every 20 ms, and right after an accepted command, the state goes out — the 50 Hz ones built just
  after a tick has sent its command, in the idle rest of the period (≈ 0.3 ms of JSON work that
  holds the GIL);
- queued events are flushed.

Part of :class:`server.nodes.control.ControlNode` (a mixin).
"""

from __future__ import annotations

import json
import queue
import threading
import time

import zenoh

from seiko_teleop.controller.errors import SensorError
from seiko_teleop.controller.estimation import check_measurements
from seiko_teleop.server.bus import Bus, Latest
from seiko_teleop.server.nodes.state import STATS_WINDOW, message, snapshot
from seiko_teleop.server.protocol import PROTOCOL, STATE_RATE_HZ, ControlEvent


class StatePublisher:
    """The control node's state message, events and their publishing loop."""

    def _event(self, level: str, text: str) -> None:
        self.events.append(ControlEvent(protocol=PROTOCOL, time=self.sensor_time, level=level, text=text).to_json())
        self.wake.set()

    @staticmethod
    def _json(latest: Latest, max_age: float):
        raw = latest.peek()
        return json.loads(raw) if raw is not None and latest.age() < max_age else None

    def solver(self) -> dict:
        r, p = self.session.last, self.pipeline          # the last tick's output (None before the first)
        last = self.timing.summary(last=500)
        return {"retargeting": r.report.status if r else None, "controller": r.controller_status if r else None,
                "faults": p.controller_faults + p.retargeter.faults, "controller_faults": p.controller_faults,
                "retargeting_faults": p.retargeter.faults,
                "last_error": (r.controller_error or r.report.error) if r else None,
                "retargeting_ms": r.retargeting_ms if r else 0.0,
                "tick_ms": float(self.timing.tick[(self.timing.n - 1) % STATS_WINDOW]),
                "controller_ms": r.controller_ms if r else 0.0,
                **{k: last.get(k) for k in ("tick_ms_p99", "loop_ms_p99", "tick_hz")},
                "deadline_misses": self.timing.misses, "ticks": self.timing.n, "tick_errors": self.tick_errors,
                "init_failures": self.init_failures}

    def state(self) -> dict:
        with self.lock:
            snap = snapshot(self.pipeline, self._measured(), self.m.joint_positions if self.epoch else None,
                            self.m.joint_torques if self.epoch else None, self.m.imu_quaternion if self.epoch else None)
            solver = self.solver()
            extra = {"time": self.sensor_time, "control_time": self.control_time(),
                     "pipeline_time": self.session.pipeline_time, "robot_link": self.link,
                     "session": self.session_id, "session_seq": self.session_published,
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
                self._flush_session()                # before the state that announces their seq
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
