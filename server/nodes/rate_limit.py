"""Per-client rate limits on the command path (issue 15, item 8).

A client floods ``P/control/command`` (2000 concurrent ``move`` queries dropped the robot link 8
times in 3 s): each command takes the control node's lock between ticks. Every client gets a token
bucket of :data:`COMMAND_RATE_HZ` commands per second (bursts of :data:`COMMAND_BURST`), and all
clients together :data:`TOTAL_RATE_HZ`; a command over either is refused at once, before it is
parsed, with ``field: rate`` and a message that says so (kind ``refused``: HTTP 409).

A client is named by the query's Zenoh source id, else its attachment (:meth:`server.bus.Bus.request`
attaches its session id), else ``anonymous`` (one bucket for every client that names itself by
neither). A client can claim any name: the total bucket is what a forged name cannot escape.
"""

from __future__ import annotations

import time
from collections import OrderedDict

COMMAND_RATE_HZ = 100.0     # commands/s per client (a browser drag sends at most ~30/s)
COMMAND_BURST = 200         # commands a client may send at once
TOTAL_RATE_HZ = 400.0       # commands/s over every client
MAX_CLIENTS = 256           # buckets kept (least recently used dropped)


def client_of(query) -> str:
    """A name for the sender of a Zenoh query (see the module docstring)."""
    info = getattr(query, "source_info", None)
    if info is not None and getattr(info, "source_id", None) is not None:
        return str(info.source_id.zid)
    att = getattr(query, "attachment", None)
    if att is not None:
        try:
            return att.to_bytes()[:64].decode("utf-8", "replace")
        except AttributeError:
            pass
    return "anonymous"


class _Bucket:
    __slots__ = ("tokens", "stamp")

    def __init__(self, tokens: float, stamp: float):
        self.tokens, self.stamp = tokens, stamp

    def take(self, rate: float, burst: float, now: float) -> bool:
        self.tokens = min(burst, self.tokens + (now - self.stamp) * rate)
        self.stamp = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


class ClientRates:
    """Token buckets per client and over all of them; :meth:`check` returns None or a refusal message."""

    def __init__(self, rate: float = COMMAND_RATE_HZ, burst: int = COMMAND_BURST, total: float = TOTAL_RATE_HZ,
                 clock=time.monotonic):
        self.rate, self.burst, self.total, self.clock = rate, burst, total, clock
        self.clients: OrderedDict[str, _Bucket] = OrderedDict()
        self.all = _Bucket(2.0 * burst, clock())
        self.refused = 0

    def check(self, client: str) -> str | None:
        now = self.clock()
        bucket = self.clients.pop(client, None) or _Bucket(float(self.burst), now)
        self.clients[client] = bucket
        if len(self.clients) > MAX_CLIENTS:
            self.clients.popitem(last=False)
        if not bucket.take(self.rate, self.burst, now):
            self.refused += 1
            return (f"more than {self.rate:g} commands/s from this client (bursts of {self.burst}): refused; "
                    f"send fewer (one move per effector per control tick is enough)")
        if not self.all.take(self.total, 2.0 * self.burst, now):
            self.refused += 1
            return f"more than {self.total:g} commands/s from all clients together: refused; try again shortly"
        return None
