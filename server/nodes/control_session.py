"""The control node's session stream: ``P/control/session`` and ``P/control/session/log``.

Part of :class:`server.nodes.control.ControlNode` (a mixin). Every (re)initialisation starts a new
control session (a random id; a restarted control node starts a new one on the same robot epoch):
its ``start`` message, then one ``command`` message per accepted operator command, stamped by the
loop's tick (:meth:`server.session.ControlSession._stamp`, a deque append) and encoded and published
by the publisher thread (:meth:`_flush_session`), never by the loop. The node keeps nothing more than
the session's compact command log it kept before (:data:`server.session.MAX_LOGGED`); the recorder
builds the scenario (:mod:`server.session_stream`). ``P/control/session/log`` answers messages again
by seq, a page at a time, for a recorder that missed some (on demand only: nothing asks it while no
message is missing).
"""

from __future__ import annotations

import random
import threading
from collections import deque

from seiko_teleop.server.bus import query_object
from seiko_teleop.server.protocol import error_reply
from seiko_teleop.server.session_stream import PAGE, command_message, log_reply, start_message

OUTBOX = 10_000        # stamped messages waiting for the publisher (drained every ≤ 10 ms; overflow = a gap)


class SessionStreamer:
    """``P/control/session`` of the control node."""

    def _init_session_stream(self) -> None:
        self.session_id: int | None = None
        self.session_out: deque = deque(maxlen=OUTBOX)
        self.session_published = 0                    # the last seq put on the bus in the current session
        self._session_head = None                     # (epoch, session, robot time, controller, scenario)
        self._start_bytes: bytes | None = None
        self._start_lock = threading.Lock()
        self.session.on_stamp = self._on_stamp

    def _on_stamp(self, seq: int, at: float, raw: bytes) -> None:       # the loop's tick: an append only
        self.session_out.append((self.epoch, self.session_id, seq, at, raw))

    def _new_session(self, epoch: int) -> None:
        """After a (re)initialisation (the loop, under the lock): a new session id and its start message
        queued (encoded by the publisher: the scenario's YAML is ms of work)."""
        self.session_id = random.getrandbits(32)
        self.session_published = 0
        self._session_head = (epoch, self.session_id, self.t_init, self.session.start_mode, self.scenario)
        with self._start_lock:
            self._start_bytes = None
        self.session_out.append(("start", self.session_id))

    def _start_message(self, session: int) -> bytes | None:
        with self._start_lock:
            head = self._session_head
            if head is None or head[1] != session:
                return None
            if self._start_bytes is None:
                self._start_bytes = start_message(*head)
            return self._start_bytes

    def _flush_session(self) -> None:
        """Publish the queued session messages (the publisher thread, before the state)."""
        while self.session_out:
            item = self.session_out.popleft()
            if item[0] == "start":
                raw = self._start_message(item[1])
                if raw is not None:
                    self.pub_session.put(raw)
                continue
            epoch, session, seq, at, event = item
            self.pub_session.put(command_message(epoch, session, seq, at, event))
            if session == self.session_id:
                self.session_published = seq

    def session_log_query(self, query) -> bytes | dict:
        """``P/control/session/log`` ``{"session", "from", "to"}``: the current session's messages
        with seq ``from``…``to`` (inclusive, at most :data:`PAGE`; 0 is the start message) that the
        node still holds, in a reply whose ``last`` is the session's last seq. Another session is
        ``not_found`` (its log went with the control node that ran it)."""
        obj, refusal = query_object(query, "", '{"session", "from", "to"}')
        if refusal is not None:
            return refusal
        for key in ("session", "from", "to"):
            if isinstance(obj.get(key), bool) or not isinstance(obj.get(key), int) or obj[key] < 0:
                return error_reply(key, f"a non-negative integer is required, got {obj.get(key)!r}"[:200])
        with self.lock:
            session, epoch, last = self.session_id, self.epoch, self.session.commands_stamped
            if obj["session"] != session or session is None:
                return error_reply("session", f"session {obj['session']} is not this control node's current "
                                              f"session ({session}): its log is gone", "not_found")
            first, to = obj["from"], min(obj["to"], obj["from"] + PAGE - 1, last)
            kept = self.session.logged(first, to)
        messages = [command_message(epoch, session, seq, at, raw) for seq, at, raw in kept]
        if first == 0:
            start = self._start_message(session)
            messages = ([start] if start is not None else []) + messages
        return log_reply(epoch, session, last, messages)
