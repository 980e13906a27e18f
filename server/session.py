"""One control session: the timed pipeline, the commands, and what the ticks did.

:class:`ControlSession` is the part of a run that the lockstep runner (:mod:`server.runner`) and
the live control node (:mod:`server.nodes.control`) share:

- the pipeline (:class:`server.pipeline.Pipeline`: estimation → retargeting → controller, each
  stage timed in wall-clock ms with ``time.perf_counter``), reset at a posture with contacts;
- the scenario timeline (:class:`server.pipeline.CommandDispatcher`: events due at a time, streamed
  velocities renewed every tick) and live commands, validated once against the robot and the
  current contacts (:func:`server.nodes.commands.check_rules`) and applied directly to the
  Retargeter's operator API;
- phase and fault tracking: contact phase changes, controller and retargeting faults, reported as
  log lines through ``log(level, text, t)``.

Times ``t`` are the scenario timeline's seconds (simulated, or robot time since the
(re)initialisation in the live node).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from seiko_teleop.controller.errors import CommandError
from seiko_teleop.server.pipeline import CommandDispatcher, KinematicPlant, Pipeline, TickOutput, describe
from seiko_teleop.server.scenario import Event, RobotInfo, Scenario

MAX_LISTED = 20       # solver failures listed individually (the count is always complete)
MAX_LOGGED = 100_000  # live commands kept per epoch for its scenario (later ones are counted, not kept)
# Each logged command is kept as (control time, the event's compact JSON bytes): ≈ 0.2 kB (a move: a
# 2-tuple, a float and ≈ 80 bytes of JSON), so the log is bounded by ≈ 20 MB at MAX_LOGGED. Kept as the
# pydantic Event it was ≈ 1.3 kB per command (the Event, its model_copy and the parsed command it held:
# tracemalloc, issue 15 item 9), 130 MB at the bound and 6 % of the control node per 30 min at 5 moves/s.

LogSink = Callable[[str, str, float], None]     # (level, text, t)


def logged_event(at: float, raw: bytes) -> Event:
    """A command log entry (the event's compact JSON without ``at``) back as the scenario event it
    was logged from, at ``at`` s."""
    return Event.model_validate_json(b'{"at":%r%s' % (at, b"," + raw[1:] if raw != b"{}" else b"}"))


def _no_log(level: str, text: str, t: float) -> None:
    """The default log sink: nothing."""


class ControlSession:
    """The pipeline of ``robot`` in ``mode`` driven by ``scenario``'s events and live commands.

    ``physics``: a robot (simulated or real) executes the commands (False: kinematic runs only).
    ``plant``: what a ``disturbance`` event is handed to (``disturb(d, t) → note | None``).
    ``every_fault``: log each failing tick (the lockstep runner's recording) instead of only the
    transitions into and out of a fault (the live node's event stream).
    """

    def __init__(self, robot, mode: str, scenario: Scenario, *, physics: bool = True, plant=None,
                 log: LogSink = _no_log, every_fault: bool = False):
        self.robot, self.scenario = robot, scenario
        self.info = RobotInfo.from_robot(robot)
        self.pipeline = Pipeline(robot, mode, physics)
        self.retargeter = self.pipeline.retargeter
        self.plant = plant if plant is not None else KinematicPlant()
        self.log, self.every_fault = log, every_fault
        self.commands = CommandDispatcher(scenario, self.retargeter, self.pipeline, self.plant)
        self.last: TickOutput | None = None
        self.fault = False                  # the last tick failed (controller or retargeting)
        self.controller_faults = 0          # ticks whose controller failed (held the last command)
        self.solver_failures = 0            # ticks whose retargeting failed
        self.failure_list: list[dict] = []
        self.phase_changes: list[dict] = []
        self.keep_phase_changes = True      # the live node keeps none (it runs for days)
        self._phases = {n: s.phase for n, s in self.retargeter.contacts.items()}
        self._log: list[tuple[float, bytes]] = []   # live commands applied since the reset: (pipeline_time, JSON)
        self.commands_dropped = 0               # beyond MAX_LOGGED
        self._unstamped: list[bytes] = []       # applied since the last tick: stamped with that tick's time
        self.commands_stamped = 0               # since the reset, kept or dropped: the last one's seq
        self.on_stamp: Callable[[int, float, bytes], None] | None = None   # (seq, at s, JSON) of each
        self.start_mode = self.mode             # the controller mode at the reset (the scenario's ``controller``)
        self.steps = 0                          # ticks run since the reset

    @property
    def mode(self) -> str:
        return self.pipeline.mode

    # --- start -------------------------------------------------------------------------------
    def reset(self, q: np.ndarray, scenario: Scenario | None = None) -> None:
        """The pipeline at posture ``q`` (nq) with the scenario's initial contacts and normals; the
        scenario timeline restarts (``scenario`` replaces the current one)."""
        if scenario is not None:
            self.scenario = scenario
        init = self.scenario.initial
        self.pipeline.reset(q, list(init.contacts), {k: np.asarray(v, float) for k, v in init.normals.items()})
        self.commands = CommandDispatcher(self.scenario, self.retargeter, self.pipeline, self.plant)
        self._phases = {n: s.phase for n, s in self.retargeter.contacts.items()}
        self.fault = False
        self._log, self._unstamped, self.commands_dropped, self.commands_stamped = [], [], 0, 0
        self.steps = 0
        self.start_mode = self.mode

    # --- commands ----------------------------------------------------------------------------
    def apply_due(self, t: float) -> list[tuple[int, object, str | None]]:
        """Apply the scenario events due at ``t`` (s) and renew the streamed velocities. Returns
        ``(index, event, outcome)``: outcome None (applied), the :class:`CommandError` of a refused
        event, or the note (str) of an ignored one; each is logged."""
        out = []
        for index, event in self.commands.due(t):
            text = describe(event)
            try:
                note = self.commands.apply(t, event)
            except CommandError as err:
                out.append((index, event, err))
                self.log("WARN", f"events[{index}] rejected: {text}: {err}", t)
                continue
            if note is not None:
                out.append((index, event, note))
                self.log("WARN", f"events[{index}] ignored: {note}", t)
                continue
            out.append((index, event, None))
            self.log("INFO", f"events[{index}]: {text}", t)
        self.commands.renew_streams(t)
        return out

    def enabled_contacts(self) -> set[str]:
        return {n for n, s in self.retargeter.contacts.items() if s.in_contact}

    def command(self, cmd, t: float) -> None:
        """A live retargeter or controller command (a parsed :mod:`server.nodes.commands` model),
        checked once against the robot and the contacts now, then applied at ``t`` (s).

        Raises :class:`~server.nodes.commands.CommandRejected` (the state is then unchanged)."""
        from seiko_teleop.server.nodes.commands import CommandRejected, check_rules, command_action

        check_rules(cmd, self.info, self.enabled_contacts())
        try:
            self.commands.apply_action(t, cmd.type, command_action(cmd))
        except CommandRejected:
            raise
        except CommandError as err:
            raise CommandRejected(err.field, err.message, "refused") from None
        self.log_command(cmd)

    @property
    def pipeline_time(self) -> float:
        """s: ``robot.dt`` × the ticks run since the reset — the time of the tick about to run on the
        lockstep runner's clock (``t_k = k·dt``). Live it is the control time less the frames the
        node skipped (a late tick skips to the newest frame; the desired motion does not advance)."""
        return self.steps * self.robot.dt

    def log_command(self, cmd) -> None:
        """Keep an accepted live command for :meth:`as_scenario`; it is stamped with the
        :attr:`pipeline_time` of the next tick (the first one that sees it), so that a lockstep
        replay applies it before the same tick k, on the same desired motion however many frames the
        live node skipped. Called when a command arrives, never per tick.

        Kept as the event's compact JSON (defaults left out; it validates back to an equal event),
        not as the pydantic objects, which hold the parsed command: see :data:`MAX_LOGGED`."""
        from seiko_teleop.server.nodes.commands import as_event

        event = as_event(cmd)
        if cmd.type == "velocity":      # a live twist's default life is the command's, not the event model's
            event = event.model_copy(update={"velocity": event.velocity.model_copy(update={"duration": cmd.duration})})
        self._unstamped.append(event.model_dump_json(exclude_defaults=True, exclude={"at"}).encode())

    def _stamp(self, t: float) -> None:
        """Stamp the commands applied since the last tick with ``t`` (s); each gets the next sequence
        number of the session (1, 2, …) and is handed to :attr:`on_stamp` (the control node's
        ``P/control/session`` stream), kept or not."""
        at = round(t, 6)
        for raw in self._unstamped:
            self.commands_stamped += 1
            if len(self._log) < MAX_LOGGED:
                self._log.append((at, raw))
            else:
                self.commands_dropped += 1
            if self.on_stamp is not None:
                self.on_stamp(self.commands_stamped, at, raw)
        self._unstamped.clear()

    def logged(self, first: int, last: int) -> list[tuple[int, float, bytes]]:
        """``(seq, at, JSON)`` of the kept commands with sequence numbers ``first`` to ``last``
        (inclusive; a list slice: the control node answers its ``P/control/session/log`` with it)."""
        first = max(first, 1)
        return [(seq, at, raw) for seq, (at, raw) in enumerate(self._log[first - 1:max(last, 0)], start=first)]

    @property
    def commands_logged(self) -> int:
        """Live commands in the log (at most :data:`MAX_LOGGED`; later ones are :attr:`commands_dropped`)."""
        return len(self._log)

    @property
    def command_log(self) -> list[Event]:
        """The logged live commands as scenario events, ``at`` = the pipeline time that first saw them."""
        return [logged_event(at, raw) for at, raw in self._log]

    def log_snapshot(self) -> tuple:
        """What :meth:`as_scenario` reads, copied (a list copy); the events can then be built later."""
        return self.scenario, self.start_mode, list(self._log)

    def as_scenario(self, name: str, duration: float, description: str = "", snapshot: tuple | None = None) -> Scenario:
        """The scenario of this session since its reset: the current scenario's robot, world, model
        error, gains and initial state, the controller mode at the reset, its own (timeline) events
        and the logged live commands at their control times, ``duration`` s long. ``snapshot``: a
        :meth:`log_snapshot` taken earlier (default: now).

        O(session): the live control node never builds it (the recorder builds the same scenario from
        the ``P/control/session`` stream, :mod:`server.session_stream`); it is the in-process view of
        the same log (tests, a lockstep caller)."""
        scenario, start_mode, log = snapshot if snapshot is not None else self.log_snapshot()
        keep = [e for e in scenario.events if e.at <= duration + 1e-9]
        logged = [logged_event(at, raw) for at, raw in log]
        events = sorted(keep + logged, key=lambda e: e.at)    # stable: equal times keep their order
        return scenario.model_copy(update={
            "name": name, "description": description, "duration": max(duration, 1e-3),
            "controller": start_mode, "events": events})

    # --- one tick ----------------------------------------------------------------------------
    def step(self, measurement, t: float) -> TickOutput:
        """One control tick on ``measurement`` (None without physics); ``t`` (s) is the time of the
        state it produces, for the logs. Tracks faults and contact phases."""
        if self._unstamped:
            self._stamp(self.pipeline_time)
        self.steps += 1
        out = self.pipeline.step(measurement)
        self.last = out
        failed = not (out.controller_ok and out.report.ok)
        if not out.controller_ok:
            self.controller_faults += 1
        if not out.report.ok:
            self.solver_failures += 1
            if len(self.failure_list) < MAX_LISTED:
                self.failure_list.append({"time": t, "status": out.report.status, "error": out.report.error})
        if self.every_fault:
            if not out.controller_ok:
                self.log("ERROR", f"controller fault (last command held): {out.controller_error}", t)
            if not out.report.ok:
                self.log("ERROR", f"solver failure: {out.report.error}", t)
        elif failed and not self.fault:
            self.log("ERROR", f"solver fault (holding the last safe command): "
                              f"{out.controller_error or out.report.error}", t)
        elif self.fault and not failed:
            self.log("INFO", "solver recovered", t)
        self.fault = failed
        self._track_phases(t)
        return out

    def _track_phases(self, t: float) -> None:
        for name, s in self.retargeter.contacts.items():
            if s.phase is not self._phases[name]:
                if self.keep_phase_changes:
                    self.phase_changes.append({"time": t, "effector": name, "from": self._phases[name].value,
                                               "to": s.phase.value})
                self.log("INFO", f"{name}: {self._phases[name].value} → {s.phase.value}", t)
                self._phases[name] = s.phase
