"""Zenoh sessions for the SEIKO nodes: configuration, liveliness, JSON requests, latest-value slots.

Topology (``docs/protocol.md``, *Configuration*): one **hub** — a Zenoh peer listening on
``tcp/127.0.0.1:7448`` (``seiko bus``, or inside ``seiko run``) — and every node a **client** of it.
Multicast scouting and gossip are off, so nothing leaves loopback and nothing is discovered by
accident. Why clients: Zenoh 1.x peers do not route for other peers, so with gossip off a star of
peers would only hear the hub; a peer routes for its clients. ``--zenoh-config FILE`` replaces all
of this with a JSON5 file (several machines: ``docs/zenoh-multi-machine.json5``).

Threading rules (Zenoh's): no Zenoh call and no blocking inside a callback; callbacks only copy
into a :class:`Latest` slot or a deque. High-rate streams use ``RingChannel(1)`` and a blocking
``recv()`` on the thread that consumes them.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import zenoh

from seiko_teleop.server.protocol import DEFAULT_PORT, DEFAULT_PREFIX, Keys, dumps, error_reply, loads

DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
_LOG_INIT = False


def init_log() -> None:
    """Zenoh's own log at ``error`` unless ``RUST_LOG`` says otherwise (once per process)."""
    global _LOG_INIT
    if not _LOG_INIT:
        zenoh.init_log_from_env_or("error")
        _LOG_INIT = True


def make_config(*, listen: list[str] | None = None, connect: list[str] | None = None,
                config_file: str | Path | None = None) -> zenoh.Config:
    """The Zenoh configuration of a node.

    ``config_file`` (JSON5) wins over everything else. Otherwise: with ``listen`` a peer listening
    on those endpoints (a hub); else a client of ``connect`` (default ``tcp/127.0.0.1:7448``).
    Multicast scouting and gossip are off in both cases.
    """
    if config_file is not None:
        return zenoh.Config.from_file(str(config_file))
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    if listen:
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(connect or [])))
    else:
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps(list(connect or [DEFAULT_ENDPOINT])))
    return conf


class BusUnavailable(RuntimeError):
    """No hub or router answered within the connect timeout."""


def open_session(*, listen=None, connect=None, config_file=None, timeout: float = 10.0) -> zenoh.Session:
    """``zenoh.open`` with retries for ``timeout`` s (nodes may start before the hub)."""
    init_log()
    deadline = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(make_config(listen=listen, connect=connect, config_file=config_file))
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                where = config_file or ", ".join(connect or [DEFAULT_ENDPOINT])
                raise BusUnavailable(f"no Zenoh hub reachable at {where} after {timeout:.0f} s ({exc}); "
                                     f"start one with `seiko bus` or give --listen") from None
            time.sleep(0.2)


class Latest:
    """A thread-safe latest-value slot (``RingChannel(1)`` semantics) with a waiting ``get``."""

    def __init__(self):
        self._cond = threading.Condition()
        self._value = None
        self._count = 0
        self.stamp = 0.0            # time.monotonic() of the last put (s)

    def put(self, value) -> None:
        with self._cond:
            self._value, self.stamp = value, time.monotonic()
            self._count += 1
            self._cond.notify_all()

    @property
    def count(self) -> int:
        return self._count

    def peek(self):
        return self._value

    def age(self) -> float:
        """Seconds since the last put (inf if never)."""
        return time.monotonic() - self.stamp if self._count else float("inf")

    def wait_newer(self, count: int, timeout: float):
        """The value once more than ``count`` values were put, or None after ``timeout`` s."""
        with self._cond:
            if self._cond.wait_for(lambda: self._count > count, timeout):
                return self._value
        return None


class Bus:
    """One node's Zenoh session, its liveliness token ``P/alive/<node>`` and small helpers.

    ``announce=False``: no token until :meth:`announce`, which a node calls once its subscribers and
    queryables are declared — a client that saw ``P/alive/<node>`` then finds its queryables (the
    recorder announced before it served: a ``start`` request right after got no answer at all)."""

    def __init__(self, node: str, prefix: str = DEFAULT_PREFIX, *, listen=None, connect=None,
                 config_file=None, timeout: float = 10.0, announce: bool = True):
        self.node = node
        self.keys = Keys(prefix)
        self.session = open_session(listen=listen, connect=connect, config_file=config_file, timeout=timeout)
        self.token = None
        if announce:
            self.announce()
        self.client_id = f"{node or 'client'}:{self.session.zid()}"   # its name to rate limits (rate_limit.py)
        self._closed = False

    def announce(self) -> None:
        """Declare the liveliness token ``P/alive/<node>`` (once; nothing for an anonymous client)."""
        if self.node and self.token is None:
            self.token = self.session.liveliness().declare_token(self.keys.alive(self.node))

    # --- publishing -----------------------------------------------------------------------
    def json_publisher(self, key: str):
        return self.session.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_JSON)

    def frame_publisher(self, key: str):
        """A publisher for a 500 Hz binary stream: express (no batching), real-time priority,
        dropped rather than queued under congestion (the next frame supersedes it)."""
        return self.session.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_OCTET_STREAM,
                                              express=True, priority=zenoh.Priority.REAL_TIME,
                                              congestion_control=zenoh.CongestionControl.DROP)

    @staticmethod
    def put_json(publisher, obj: dict) -> None:
        publisher.put(dumps(obj))

    # --- request / reply ------------------------------------------------------------------
    def request(self, key: str, obj: dict | None = None, timeout: float = 2.0) -> dict | None:
        """Send a JSON query and return the first JSON reply (a dict), or None when nobody answered."""
        payload = dumps(obj) if obj is not None else None
        replies = self.session.get(key, payload=payload, timeout=timeout, attachment=self.client_id,
                                   encoding=zenoh.Encoding.APPLICATION_JSON if payload else None)
        for reply in replies:
            sample = reply.ok if reply.ok is not None else reply.err
            try:
                return json.loads(sample.payload.to_bytes())
            except (ValueError, AttributeError):
                continue
        return None

    def alive(self, timeout: float = 1.0) -> set[str]:
        """The nodes whose liveliness tokens are present now."""
        out = set()
        for reply in self.session.liveliness().get(self.keys.alive_all, timeout=timeout):
            if reply.ok is not None:
                out.add(self.keys.node_of(reply.ok.key_expr))
        return out

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                if self.token is not None:
                    self.token.undeclare()
            finally:
                self.session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def reply_json(query, obj: dict) -> None:
    """Answer a query with a JSON object on the query's own key expression."""
    query.reply(query.key_expr, dumps(obj), encoding=zenoh.Encoding.APPLICATION_JSON)


def query_json(query):
    """The JSON value of a query's payload; None if there is none; ValueError if it is not JSON or is
    nested too deeply (:func:`server.protocol.loads`)."""
    if query.payload is None:
        return None
    text = query.payload.to_bytes()
    if not text:
        return None
    return loads(text)


def query_object(query, field: str, expected: str) -> tuple[dict | None, dict | None]:
    """``(obj, None)`` for a query whose payload is a JSON object, else ``(None, error reply)``: "not
    JSON" (field ``""``) or "a JSON object EXPECTED is required" naming ``field``."""
    try:
        obj = query_json(query)
    except ValueError as exc:
        return None, error_reply("", f"not JSON: {exc}")
    if not isinstance(obj, dict):
        return None, error_reply(field, f"a JSON object {expected} is required")
    return obj, None


def add_bus_arguments(p) -> None:
    """The bus options every node takes (argparse)."""
    p.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix (default: %(default)s)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"Zenoh endpoint of the hub (default: {DEFAULT_ENDPOINT}; repeatable)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="be the hub yourself: a peer listening on ENDPOINT (e.g. tcp/127.0.0.1:7448)")
    p.add_argument("--zenoh-config", metavar="FILE", type=Path,
                   help="a Zenoh JSON5 configuration (replaces --connect/--listen; see docs/zenoh-multi-machine.json5)")


def bus_from_args(node: str, args, timeout: float = 10.0) -> Bus:
    """A node's bus from its command line, not announced yet (the node calls :meth:`Bus.announce`
    once it serves)."""
    return Bus(node, args.prefix, listen=args.listen, connect=args.connect, config_file=args.zenoh_config,
               timeout=timeout, announce=False)


def serve_queries(session: zenoh.Session, key: str, handler, name: str = "") -> threading.Thread:
    """Declare a queryable on ``key`` and answer it on a daemon thread: ``handler(query) -> dict``
    is sent as the JSON reply (``bytes`` as they are, ``application/octet-stream``). An exception in
    the handler becomes an error reply of kind
    ``unavailable`` ("internal error: …"); the thread ends when the session closes."""
    from seiko_teleop.server.protocol import error_reply

    queryable = session.declare_queryable(key, zenoh.handlers.FifoChannel(64))

    def loop():
        while True:
            try:
                query = queryable.recv()
            except zenoh.ZError:
                return                                  # session closed
            try:
                try:
                    answer = handler(query)
                except Exception as exc:  # noqa: BLE001 - a bad request must not kill the server thread
                    answer = error_reply("", f"internal error: {type(exc).__name__}: {exc}", "unavailable")
                if isinstance(answer, bytes):
                    query.reply(query.key_expr, answer, encoding=zenoh.Encoding.APPLICATION_OCTET_STREAM)
                elif answer is not None:
                    reply_json(query, answer)
            except zenoh.ZError:
                pass                                    # the caller went away
            finally:
                query.drop()

    thread = threading.Thread(target=loop, name=name or f"queryable {key}", daemon=True)
    thread._queryable = queryable                       # keep the handle alive with the thread
    thread.start()
    return thread
