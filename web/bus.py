"""The web UI's one Zenoh session: latest-value slots for the streams, liveliness, and a command sender.

Zenoh callbacks only copy the payload bytes into a slot (no decoding, no Zenoh calls, no blocking:
libraries.md B.4); the UI loop reads the slots. Commands go through a queue to one sender thread
that runs ``session.get(P/control/command, payload=json)`` and hands each reply back through
:meth:`BusClient.pop_replies`. Commands with a ``coalesce`` key (a gizmo drag, a slider) keep only
their latest value while waiting, so a burst never queues up stale targets.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import queue
import threading
import time
from dataclasses import dataclass

import zenoh

from seiko_teleop.server.bus import init_log
from seiko_teleop.server.protocol import DEFAULT_PREFIX, Keys

log = logging.getLogger(__name__)


@dataclass
class Slot:
    """The latest payload of one key: raw bytes, a counter and the wall time it arrived."""

    payload: bytes | None = None
    seq: int = 0
    stamp: float = 0.0


@dataclass
class Reply:
    """What the control node answered to one command (or why there was no answer)."""

    command: dict
    ok: bool
    message: str
    field: str | None = None
    result: dict = dataclasses.field(default_factory=dict)


def describe_reply(command: dict, raw: dict | None, error: str | None = None) -> Reply:
    """A :class:`Reply` from the decoded reply JSON (``docs/protocol.md``) or a transport error."""
    kind = command.get("type", "?")
    if raw is None:
        return Reply(command, False, error or "no reply")
    if raw.get("ok"):
        result = raw.get("result") or {}
        where = result.get("path") if isinstance(result, dict) else None
        return Reply(command, True, f"{kind}: ok" + (f" ({where})" if where else ""),
                     result=result if isinstance(result, dict) else {})
    err = raw.get("error") or {}
    fld = err.get("field")
    msg = err.get("message") or "refused"
    return Reply(command, False, f"{kind} refused: {fld + ': ' if fld else ''}{msg}", field=fld)


def _open(config: zenoh.Config, timeout: float) -> zenoh.Session:
    """``zenoh.open`` retried for ``timeout`` s: the hub may start after the UI."""
    init_log()
    deadline = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError:
            if time.monotonic() >= deadline:
                raise
            time.sleep(0.2)


class BusClient:
    """Subscribes to the robot and control streams and sends teleop commands (one session)."""

    def __init__(self, config: zenoh.Config, prefix: str = DEFAULT_PREFIX, command_timeout: float = 3.0,
                 open_timeout: float = 10.0):
        self.keys = k = Keys(prefix)
        self.command_timeout = command_timeout
        self._lock = threading.Lock()
        self._slots: dict[str, Slot] = {k: Slot() for k in ("truth", "state", "status")}
        self._events: collections.deque[bytes] = collections.deque(maxlen=200)
        self._replies: collections.deque[Reply] = collections.deque(maxlen=200)
        self._decoded: dict[str, tuple[int, dict | None]] = {}   # UI loop only
        self._alive: dict[str, float] = {}
        self._pending: dict[str, dict] = {}          # coalesce key -> latest command
        self._queue: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self.session = _open(config, open_timeout)
        self._subs = [
            self.session.declare_subscriber(k.robot_truth, self._slot_cb("truth")),
            self.session.declare_subscriber(k.control_state, self._slot_cb("state")),
            self.session.declare_subscriber(k.robot_status, self._slot_cb("status")),
            self.session.declare_subscriber(k.control_events, self._on_event),
            self.session.liveliness().declare_subscriber(k.alive_all, self._on_alive, history=True),
        ]
        self._token = self.session.liveliness().declare_token(k.alive("web"))
        self._sender = threading.Thread(target=self._send_loop, name="web-command-sender", daemon=True)
        self._sender.start()

    # --- Zenoh callbacks (copy only) -----------------------------------------------------------------
    def _slot_cb(self, name: str):
        slot = self._slots[name]

        def cb(sample: zenoh.Sample) -> None:
            data = sample.payload.to_bytes()
            with self._lock:
                slot.payload, slot.seq, slot.stamp = data, slot.seq + 1, time.monotonic()
        return cb

    def _on_event(self, sample: zenoh.Sample) -> None:
        data = sample.payload.to_bytes()
        with self._lock:
            self._events.append(data)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        node = self.keys.node_of(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._alive.pop(node, None)
            else:
                self._alive[node] = time.monotonic()

    # --- reads for the UI loop -----------------------------------------------------------------------
    def latest(self, name: str) -> tuple[int, dict | None, float]:
        """``(seq, decoded JSON or None, age s)`` of the latest ``truth`` / ``state`` / ``status``."""
        with self._lock:
            slot = self._slots[name]
            payload, seq, stamp = slot.payload, slot.seq, slot.stamp
        if payload is None:
            return 0, None, float("inf")
        cached = self._decoded.get(name)
        if cached is not None and cached[0] == seq:
            return seq, cached[1], time.monotonic() - stamp
        try:
            value = json.loads(payload)
        except (ValueError, UnicodeDecodeError):
            log.warning("undecodable %s payload (%d bytes)", name, len(payload))
            value = None
        if not isinstance(value, dict):
            value = None
        self._decoded[name] = (seq, value)
        return seq, value, time.monotonic() - stamp

    def alive(self) -> set[str]:
        """Names of the nodes whose liveliness token is present (``P/alive/<node>``)."""
        with self._lock:
            return set(self._alive)

    def pop_events(self) -> list[dict]:
        with self._lock:
            raw, self._events = list(self._events), collections.deque(maxlen=200)
        out = []
        for data in raw:
            try:
                out.append(json.loads(data))
            except (ValueError, UnicodeDecodeError):
                out.append({"level": "warning", "text": data.decode("utf-8", "replace")})
        return out

    def pop_replies(self) -> list[Reply]:
        with self._lock:
            out = list(self._replies)
            self._replies.clear()
        return out

    # --- queries (called from worker threads, never from a Zenoh callback) ---------------------------
    def query_json(self, key: str, timeout: float = 2.0):
        """Decoded JSON of the first OK reply to the key expression ``key``, or ``None``."""
        try:
            for reply in self.session.get(key, timeout=timeout):
                if reply.ok is not None:
                    return json.loads(reply.ok.payload.to_bytes())
        except Exception as exc:   # noqa: BLE001 - a transport failure is reported as "no answer"
            log.warning("query %s failed: %s", key, exc)
        return None

    def query_bytes(self, key: str, request: dict, timeout: float = 5.0) -> bytes | None:
        """The payload of the first OK, non-JSON reply to ``key`` with the JSON ``request`` (a mesh of
        ``P/robot/mesh``), or ``None`` (no answer, or an error reply: logged)."""
        try:
            for reply in self.session.get(key, payload=json.dumps(request), timeout=timeout,
                                          encoding=zenoh.Encoding.APPLICATION_JSON):
                if reply.ok is None:
                    continue
                if str(reply.ok.encoding).startswith("application/json"):
                    log.warning("%s %s: %s", key, request, reply.ok.payload.to_string()[:200])
                    return None
                return reply.ok.payload.to_bytes()
        except Exception as exc:   # noqa: BLE001 - a transport failure is reported as "no answer"
            log.warning("query %s failed: %s", key, exc)
        return None

    # --- commands -------------------------------------------------------------------------------------
    def send(self, command: dict, coalesce: str | None = None) -> None:
        """Queue a teleop command; with ``coalesce``, a newer command of the same key replaces it."""
        command = {k: v for k, v in command.items()}
        if coalesce is None:
            self._queue.put(("cmd", command))
            return
        with self._lock:
            fresh = coalesce not in self._pending
            self._pending[coalesce] = command
        if fresh:
            self._queue.put(("key", coalesce))

    def _send_loop(self) -> None:
        while not self._stop.is_set():
            try:
                kind, item = self._queue.get(timeout=0.2)
            except queue.Empty:
                continue
            if kind == "stop":
                return
            if kind == "key":
                with self._lock:
                    command = self._pending.pop(item, None)
                if command is None:
                    continue
            else:
                command = item
            reply = self._query_command(command)
            with self._lock:
                self._replies.append(reply)

    def _query_command(self, command: dict) -> Reply:
        payload = json.dumps(command)
        try:
            replies = self.session.get(self.keys.control_command, payload=payload, timeout=self.command_timeout,
                                       encoding=zenoh.Encoding.APPLICATION_JSON)
            for reply in replies:
                if reply.ok is not None:
                    try:
                        raw = json.loads(reply.ok.payload.to_bytes())
                    except (ValueError, UnicodeDecodeError):
                        return describe_reply(command, None, "undecodable reply")
                    return describe_reply(command, raw if isinstance(raw, dict) else None, "bad reply")
                err = reply.err.payload.to_string() if reply.err is not None else ""
                try:
                    raw = json.loads(err)
                    if isinstance(raw, dict) and "error" in raw:
                        return describe_reply(command, raw)
                except ValueError:
                    pass
                return describe_reply(command, None, f"{command.get('type')}: error reply: {err}")
        except Exception as exc:   # noqa: BLE001 - shown to the user, the UI keeps running
            return describe_reply(command, None, f"{command.get('type')}: not sent: {exc}")
        return describe_reply(command, None, f"{command.get('type')}: no reply from the control node "
                                             f"within {self.command_timeout:g} s")

    def close(self) -> None:
        self._stop.set()
        self._queue.put(("stop", None))
        self._sender.join(timeout=self.command_timeout + 1)
        try:
            self._token.undeclare()
            for sub in self._subs:
                sub.undeclare()
        finally:
            self.session.close()
