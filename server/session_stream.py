"""The control session as a stream (``P/control/session``, docs/protocol.md *Live sessions as scenarios*).

The control node publishes, per control session (one per (re)initialisation: a new robot epoch or a
restarted control node), a ``start`` message (seq 0: the scenario, the controller mode, the robot
time of the start) and one ``command`` message per accepted operator command (seq 1, 2, …: the
event and the pipeline time ``at`` of the tick that first saw it). Both are built here as compact
JSON bytes from what the control node already keeps (:mod:`server.session`), off its loop.

The recorder rebuilds the session scenario from them (:class:`SessionLog`), so the control node never
builds an O(session) answer; a gap in the sequence numbers is asked again, once, from the control
node's log (``P/control/session/log``, a page of at most :data:`PAGE` messages per request).
"""

from __future__ import annotations

import json

from seiko_teleop.server.messages import SessionMessage
from seiko_teleop.server.protocol import PROTOCOL, dumps
from seiko_teleop.server.scenario import RobotInfo, Scenario, parse_scenario, parse_yaml
from seiko_teleop.server.session import MAX_LOGGED, logged_event

PAGE = 1000            # messages per P/control/session/log answer (≈ 0.2 MB at most)


def command_message(epoch: int, session: int, seq: int, at: float, raw: bytes) -> bytes:
    """A ``command`` message: ``raw`` is the event's compact JSON without ``at`` (server.session)."""
    return b'{"protocol":%d,"kind":"command","epoch":%d,"session":%d,"seq":%d,"at":%r,"event":%s}' % (
        PROTOCOL, epoch, session, seq, at, raw)


def start_message(epoch: int, session: int, robot_time: float, controller: str, scenario: Scenario) -> bytes:
    """The ``start`` message (seq 0) of a session: the control node's scenario as YAML text."""
    return dumps({"protocol": PROTOCOL, "kind": "start", "epoch": epoch, "session": session, "seq": 0, "at": 0.0,
                  "robot_time": robot_time, "controller": controller, "scenario": scenario.to_yaml()})


def log_reply(epoch: int, session: int, last: int, messages: list[bytes]) -> bytes:
    """The ``P/control/session/log`` reply around messages already encoded (no re-encoding)."""
    return b'{"ok":true,"protocol":%d,"type":"session","result":{"epoch":%d,"session":%d,"last":%d,' \
           b'"messages":[%s]}}' % (PROTOCOL, epoch, session, last, b",".join(messages))


def ranges(seqs: list[int]) -> list[list[int]]:
    """Sorted integers as inclusive ``[first, last]`` runs: ``[1, 2, 3, 7]`` → ``[[1, 3], [7, 7]]``."""
    out: list[list[int]] = []
    for s in seqs:
        if out and s == out[-1][1] + 1:
            out[-1][1] = s
        else:
            out.append([s, s])
    return out


class SessionLog:
    """One control session as the recorder received it: the start message and the commands by seq.

    :attr:`last` is the highest sequence number known to exist (received, or announced by a
    ``P/control/state`` message's ``session_seq``), so a lost last message is a gap too."""

    def __init__(self, epoch: int, session: int):
        self.epoch, self.session = epoch, session
        self.start: SessionMessage | None = None
        self.commands: dict[int, tuple[float, bytes]] = {}     # seq → (at s, the event's JSON without at)
        self.last = 0
        self.received = self.recovered = self.not_kept = 0      # live; asked again; beyond MAX_LOGGED

    def add(self, msg: SessionMessage, recovered: bool = False) -> list[list[int]]:
        """Keep one message; returns the gap it reveals (``[[first, last]]`` seq not received before
        it and not held), empty when it follows on."""
        if msg.seq == 0:
            self.start = msg
        elif msg.seq not in self.commands:
            if len(self.commands) < MAX_LOGGED:
                self.commands[msg.seq] = (msg.at, json.dumps(msg.event, separators=(",", ":")).encode())
            else:
                self.not_kept += 1
        if recovered:
            self.recovered += 1
            return []
        self.received += 1
        gap = [s for s in range(self.last + 1, msg.seq) if s not in self.commands]
        self.last = max(self.last, msg.seq)
        return ranges(gap)

    def announce(self, seq: int) -> None:
        """A state message says the session's commands go up to ``seq``."""
        self.last = max(self.last, seq)

    def missing(self) -> list[list[int]]:
        """Inclusive seq ranges in ``[0, last]`` not held (``[0, 0]``: the start message)."""
        held = self.commands
        return ranges(([0] if self.start is None else []) + [s for s in range(1, self.last + 1) if s not in held])

    def scenario(self, name: str, duration: float, info: RobotInfo | None = None) -> Scenario:
        """The session as a scenario — exactly :meth:`server.session.ControlSession.as_scenario` of the
        control node's own log: its scenario, the controller mode at the start, the scenario's own events
        up to ``duration`` and the commands held at their pipeline times (sorted by time, the
        scenario's events first at equal times, commands in seq order), ``duration`` s long. The
        description says which messages are missing. Raises :class:`server.scenario.ScenarioError`
        (also when the start message is missing: nothing to start from)."""
        from seiko_teleop.server.scenario import ScenarioError

        if self.start is None:
            raise ScenarioError([("session", f"the start message of session {self.session} was not received "
                                             "and the control node no longer has it: no initial state")])
        base = parse_yaml(self.start.scenario, info)
        logged = [logged_event(at, raw) for _, (at, raw) in sorted(self.commands.items())]
        duration = max(duration, max((e.at for e in logged), default=0.0), 1e-3)
        keep = [e for e in base.events if e.at <= duration + 1e-9]
        gaps = self.missing()
        note = "" if not gaps else (f" INCOMPLETE: {sum(b - a + 1 for a, b in gaps)} operator commands missing "
                                    f"(seq {', '.join(f'{a}-{b}' if a != b else str(a) for a, b in gaps)}), lost "
                                    "on the bus and no longer in the control node's log.")
        scn = base.model_copy(update={
            "name": name, "duration": duration, "controller": self.start.controller,
            "events": sorted(keep + logged, key=lambda e: e.at),
            "description": f"Live session {self.session} of robot epoch {self.epoch}: {len(logged)} operator "
                           f"commands at their control times (seiko run; replay with seiko scenario run).{note}"})
        # the loader's checks, as `seiko scenario run` will make them on the file (the YAML of to_yaml
        # loads back to the same document: tests/test_command_log.py)
        return parse_scenario(scn.to_data(), info)
