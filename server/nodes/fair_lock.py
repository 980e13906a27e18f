"""A re-entrant lock handed to its waiters in arrival order.

A node's hot loop (the control node's tick, the recorder's logging) takes its lock for each unit of
work and takes it again at once. With :class:`threading.Lock` or :class:`threading.RLock` a releasing
thread that still holds the GIL usually wins the next acquire before the woken waiter runs, so a
command handler or a recording request can wait for as long as the loop stays busy: seconds on a
loaded 2-core machine (an ``RLock`` waiter measured here: median 0.4 ms, max 8 ms behind a loop of
0.5 ms units; a ``Lock`` waiter: max 84 ms, idle machine). :class:`FairLock` gives the lock, at
release, directly to the thread that has waited longest: a waiter gets it after at most one more
unit of work of each thread queued before it.
"""

from __future__ import annotations

import threading
from collections import deque


class FairLock:
    """Re-entrant, first-come first-served. ``with lock:`` or :meth:`acquire` / :meth:`release`."""

    def __init__(self) -> None:
        self._mutex = threading.Lock()        # guards the fields below, held for a few µs
        self._owner: int | None = None        # thread ident of the holder
        self._depth = 0                       # re-entry count of the holder
        self._waiters: deque = deque()        # (ident, a locked Lock released to hand over)

    def acquire(self) -> bool:
        me = threading.get_ident()
        with self._mutex:
            if self._owner == me:
                self._depth += 1
                return True
            if self._owner is None and not self._waiters:
                self._owner, self._depth = me, 1
                return True
            gate = threading.Lock()
            gate.acquire()
            self._waiters.append((me, gate))
        gate.acquire()                        # released by the holder's release: we own it now
        return True

    def release(self) -> None:
        with self._mutex:
            if self._owner != threading.get_ident():
                raise RuntimeError("FairLock released by a thread that does not hold it")
            self._depth -= 1
            if self._depth:
                return
            if self._waiters:
                self._owner, gate = self._waiters.popleft()
                self._depth = 1
                gate.release()
            else:
                self._owner = None

    def locked(self) -> bool:
        return self._owner is not None

    def __enter__(self) -> FairLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()
