"""A guard around viser's message buffers for a UI that mutates handles from its own threads.

viser wakes a connection's sender by calling ``asyncio.Event.set()`` on the buffer's
``message_event`` twice: once directly, from whatever thread pushed the message, and once through
``loop.call_soon_threadsafe``. The direct call is not thread-safe: when it races the event loop
parking a new waiter, it raises ``RuntimeError: deque mutated during iteration`` after setting the
flag but before waking that waiter, the threadsafe call is skipped, and every later ``set()`` is a
no-op (the flag is already up). That connection then never receives another message: the page
freezes (seen under load on a 2-core machine, where the UI loop pushes 25 times a second).

:func:`install` replaces each buffer's ``message_event`` with :class:`LoopEvent`, whose ``set()``
from another thread is handed to the loop. Every wake-up viser relies on goes through
``call_soon_threadsafe`` anyway, so nothing is lost; only the racy direct call is gone.
"""

from __future__ import annotations

import asyncio
import functools


class LoopEvent(asyncio.Event):
    """An ``asyncio.Event`` that is only ever set on its event loop's thread."""

    def __init__(self, loop: asyncio.AbstractEventLoop):
        super().__init__()
        self._owner = loop

    def set(self) -> None:
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self._owner:
            super().set()
            return
        try:
            self._owner.call_soon_threadsafe(super().set)
        except RuntimeError:      # the loop is closed: nobody is waiting
            pass


def install() -> None:
    """Give every viser message buffer created from now on a :class:`LoopEvent` (idempotent)."""
    from viser.infra import _async_message_buffer as amb

    cls = amb.AsyncMessageBuffer
    if getattr(cls.__init__, "_seiko_loop_event", False):
        return
    original = cls.__init__

    @functools.wraps(original)
    def __init__(self, *args, **kwargs):
        original(self, *args, **kwargs)
        self.message_event = LoopEvent(self.event_loop)

    __init__._seiko_loop_event = True
    cls.__init__ = __init__
