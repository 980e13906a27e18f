"""server/nodes/fair_lock.py: a waiter gets the lock before a busy loop takes it again; FIFO; re-entrant."""

from __future__ import annotations

import threading
import time

import pytest

from seiko_teleop.server.nodes.fair_lock import FairLock

# threads against wall-clock deadlines (5 s): in the live phase of `make test`, which has the CPU
# when it asks (the CPU-bound phase runs at idle priority beside it: scripts/run_tests.sh)
pytestmark = pytest.mark.live


def _wait_for(cond, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.0005)


def test_a_waiter_gets_the_lock_after_at_most_one_more_unit_of_a_busy_loop():
    lock, stop, units = FairLock(), threading.Event(), [0]

    def loop():                      # a hot loop: take the lock, work 0.2 ms, release, at once again
        while not stop.is_set():
            with lock:
                t = time.perf_counter() + 2e-4
                while time.perf_counter() < t:
                    pass
                units[0] += 1

    th = threading.Thread(target=loop, daemon=True)
    th.start()
    try:
        for _ in range(20):
            _wait_for(lambda: lock.locked())
            got = []

            def waiter(got=got):
                with lock:
                    got.append(units[0])

            w = threading.Thread(target=waiter)
            w.start()
            _wait_for(lambda got=got: len(lock._waiters) == 1 or got)
            queued_at = units[0]
            w.join(5.0)
            assert got, "the waiter never got the lock"
            # the unit running when it queued may finish; the loop never starts another before it
            assert got[0] - queued_at <= 1, (queued_at, got[0])
    finally:
        stop.set()
        th.join(5.0)


def test_waiters_are_served_in_arrival_order_and_the_lock_is_reentrant():
    lock, order = FairLock(), []
    lock.acquire()
    with lock:                        # re-entry by the holder
        assert lock._depth == 2
    threads = []
    for k in range(4):
        th = threading.Thread(target=lambda k=k: (lock.acquire(), order.append(k), lock.release()))
        th.start()
        _wait_for(lambda k=k: len(lock._waiters) == k + 1)
        threads.append(th)
    lock.release()
    for th in threads:
        th.join(5.0)
    assert order == [0, 1, 2, 3]
    assert not lock.locked()


def test_release_by_a_thread_that_does_not_hold_it_is_an_error():
    lock = FairLock()
    with pytest.raises(RuntimeError, match="does not hold"):
        lock.release()
    lock.acquire()
    err = []
    th = threading.Thread(target=lambda: err.append(pytest.raises(RuntimeError, lock.release)))
    th.start()
    th.join(5.0)
    assert err and lock.locked()
    lock.release()
