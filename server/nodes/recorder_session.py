"""The recorder node's session scenarios: ``P/control/session`` into ``<name>.yaml`` beside ``<name>.rrd``.

Part of :class:`server.nodes.recorder.RecorderNode` (a mixin). From its start the node keeps the
stream of the recent control sessions (:class:`server.session_stream.SessionLog`, a Zenoh callback:
a JSON parse and a dict insert per accepted operator command), recording or not, so that a recording
started mid-session still has the session from its start. A recording's scenario is the control
session of its first sample, from that session's start (the lockstep replay starts from the
scenario's initial state: the live state at a recording's start — filters, ramps, targets — is not
a scenario's ``initial``). Missing messages (seq gaps; a recorder that started after the session did)
are asked again from the control node (``P/control/session/log``), once while recording and once at
the stop; what is still missing then is listed in the stop reply (``scenario_missing``), on stderr
and in the YAML's description.
"""

from __future__ import annotations

import json
import threading
import time

import zenoh

from seiko_teleop.server.live import say
from seiko_teleop.server.messages import SessionMessage
from seiko_teleop.server.scenario import RobotInfo, ScenarioError
from seiko_teleop.server.session_stream import PAGE, SessionLog

KEEP_SESSIONS = 3          # recent control sessions kept besides the one a recording holds
CATCH_UP_TRIES, CATCH_UP_TIMEOUT_S = 10, 5.0   # a recording's asks for its session's missing messages


class SessionRecords:
    """The ``P/control/session`` side of the recorder node."""

    def _init_sessions(self) -> None:
        self.sessions: dict[int, SessionLog] = {}
        self._slock = threading.Lock()
        self.info = RobotInfo.from_robot(self.robot)
        self._subs.append(self.bus.session.declare_subscriber(self.keys.control_session, self._on_session))

    def _session_log(self, epoch: int, session: int) -> SessionLog:
        """The log of ``session`` (created; older ones beyond :data:`KEEP_SESSIONS` forgotten unless
        the recording holds them). Under :attr:`_slock`."""
        log = self.sessions.get(session)
        if log is None:
            log = self.sessions[session] = SessionLog(epoch, session)
            held = self.active.session if self.active is not None else None
            for old in list(self.sessions)[:-KEEP_SESSIONS]:
                if old != held:
                    del self.sessions[old]
        return log

    def _on_session(self, sample) -> None:           # Zenoh callback
        try:
            msg = SessionMessage.model_validate(json.loads(sample.payload.to_bytes()))
        except Exception as exc:  # noqa: BLE001 - counted and reported like any malformed message
            self.bad_messages += 1
            say("recorder", f"warning: session message dropped ({self.bad_messages} so far): {exc}"[:300])
            return
        with self._slock:
            gap = self._session_log(msg.epoch, msg.session).add(msg)
        if gap:
            say("recorder", f"warning: control session {msg.session}: messages seq "
                            f"{', '.join(f'{a}-{b}' for a, b in gap)} not received (lost on the bus, or sent before "
                            "this recorder started); asked again from the control node")

    def fetch_missing(self, log: SessionLog, timeout: float, tail: bool) -> None:
        """Ask the control node for the messages of ``log`` it lacks (and, with ``tail``, any newer than
        its last), a page of :data:`server.session_stream.PAGE` at a time; stops at the first request
        that is not answered (the control node is gone, or restarted: another session)."""
        with self._slock:
            wanted = log.missing() + ([[log.last + 1, log.last + PAGE]] if tail else [])
        for first, last in wanted:
            while first <= last:
                try:
                    reply = self.bus.request(self.keys.control_session_log,
                                             {"session": log.session, "from": first, "to": last}, timeout=timeout)
                except zenoh.ZError:
                    return
                if not (reply and reply.get("ok")):
                    return
                result = reply["result"]
                with self._slock:
                    log.announce(result["last"])
                    for m in result["messages"]:
                        log.add(SessionMessage.model_validate(m), recovered=True)
                if result["last"] < first + PAGE:
                    break
                first += PAGE

    def catch_up(self, rec) -> None:
        """On a thread of its own, once a recording has its first sample: the messages of its session
        this node lacks (usually the start message: the recorder's warm-up outlasts the control
        node's first frame), asked again until they came, the recording stopped, or
        :data:`CATCH_UP_TRIES` requests of :data:`CATCH_UP_TIMEOUT_S` went unanswered (a loaded
        control node answers late)."""
        for attempt in range(CATCH_UP_TRIES):
            with self._slock:
                log = self._session_log(rec.epoch, rec.session)
                log.announce(rec.session_seq)
                missing = log.missing()
            if not missing or self.active is not rec:
                return
            if attempt == 0:
                say("recorder", f"recording {rec.name}: control session {rec.session}: messages seq "
                                f"{', '.join(f'{a}-{b}' for a, b in missing)} not received (sent before this "
                                "recorder started, or lost on the bus); asked again from the control node")
            self.fetch_missing(log, CATCH_UP_TIMEOUT_S, tail=False)
            time.sleep(1.0)

    def write_scenario(self, rec, timeout: float = 5.0) -> dict:
        """``<name>.yaml`` beside the recording's ``.rrd``: its control session as a scenario
        (:meth:`server.session_stream.SessionLog.scenario`), ``duration`` the pipeline time of its
        last sample. Returns the stop reply's ``scenario`` (path or None), ``scenario_events``,
        ``scenario_missing`` (seq ranges) and ``scenario_recovered`` (messages asked again)."""
        out = {"scenario": None, "scenario_events": 0, "scenario_missing": [], "scenario_recovered": 0}
        if rec.session is None:
            say("recorder", f"{rec.path.name}: no sample of a control session was recorded; no .yaml written")
            return out
        with self._slock:
            log = self._session_log(rec.epoch, rec.session)
            log.announce(rec.session_seq)
        self.fetch_missing(log, timeout, tail=True)
        with self._slock:
            missing, recovered = log.missing(), log.recovered
            try:
                scn = log.scenario(rec.name, rec.pipeline_time, self.info)
            except ScenarioError as exc:
                scn, why = None, str(exc)
        out.update(scenario_missing=missing, scenario_recovered=recovered)
        if missing:
            say("recorder", f"{rec.path.name}: control session {rec.session}: messages seq "
                            f"{', '.join(f'{a}-{b}' for a, b in missing)} missing (lost on the bus and not in the "
                            f"control node's log any more); the scenario lacks those commands")
        if rec.session_ended_at is not None:
            say("recorder", f"{rec.path.name}: the control node restarted at robot time {rec.session_ended_at:.3f} s "
                            "(a new control session); the scenario covers the recording up to then")
        if scn is None:
            say("recorder", f"{rec.path.name}: the session is not a valid scenario ({why}); no .yaml written")
            return out
        path = rec.path.with_suffix(".yaml")
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(scn.to_yaml(), encoding="utf-8")
        tmp.replace(path)
        out.update(scenario=str(path), scenario_events=len(scn.events))
        return out
