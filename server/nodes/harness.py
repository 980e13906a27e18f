"""Start live-service nodes as real processes on loopback (tests and ``bench/bench_live.py``).

>>> with LocalStack() as stack:            # a hub on a free port and a private key prefix
...     stack.start("robot"); stack.start("control")
...     with stack.client() as bus:        # a plain Zenoh client of the hub (server.bus.Bus)
...         state = stack.wait_state(bus, lambda s: s["robot_link"] == "ok")

Each node runs ``python -m server.cli <node> --connect tcp/127.0.0.1:<port> --prefix <prefix>``;
its stdout/stderr go to ``<log_dir>/<node>.log``. ``realtime="off"`` starts the hub, robot and
control at ordinary priority (the tests: SCHED_FIFO nodes starve everything else on 2 cores).

Waits are given in seconds of an unloaded machine. A :class:`Deadline` moves back by the time the
machine stalled while waiting — this process overslept its polls, or the robot's simulated time
fell behind the wall clock — and stretches with the load average beyond 2 runnable tasks per core,
up to ``STRETCH`` × the timeout; a timeout says how much it stalled and how loaded the machine was.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import tempfile
import time
import urllib.request
import uuid
from pathlib import Path

import zenoh

from seiko_teleop.server import SEIKO_CLI
from seiko_teleop.server.bus import Bus

STRETCH = 3.0          # a deadline grows by the measured stall up to this many times its timeout
POLL_SLACK = 0.02      # s a poll may oversleep before the excess counts as a stall
REALTIME_NODES = ("bus", "robot", "control")   # the nodes with a --realtime option


def api_health(port: int, timeout: float = 5.0) -> dict | None:
    """``GET /api/health`` of the API node on loopback ``port`` (JSON), or None when it does not answer
    within ``timeout`` s."""
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health", timeout=timeout) as r:
            return json.loads(r.read())
    except OSError:
        return None


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Deadline:
    """``timeout`` s of wall time, stretched by the load and pushed back by the measured stall (at
    most to ``STRETCH`` × timeout).

    Call :meth:`sleep` between polls: its oversleep beyond ``POLL_SLACK`` is counted as a stall of
    this process; :meth:`lag` reports another stall (the robot's simulated time behind the wall
    clock). ``str(deadline)`` says what was measured, for the timeout's message.
    """

    def __init__(self, timeout: float):
        self.timeout = float(timeout)
        self.start = time.monotonic()
        self.cores = os.cpu_count() or 1
        self.overslept = 0.0           # s this process was not scheduled on time while polling
        self.robot_lag = 0.0           # s the robot's simulated time fell behind the wall clock

    @property
    def stalled(self) -> float:
        return max(self.overslept, self.robot_lag)

    def overload(self) -> float:
        """The 1-minute load average per core over 2, at least 1: the factor a wait stretches by when
        the processes waited on queue behind others (which this process's polls cannot see)."""
        return max(1.0, os.getloadavg()[0] / self.cores / 2.0)

    def expired(self) -> bool:
        allowed = self.timeout * min(STRETCH, self.overload()) + self.stalled
        return time.monotonic() - self.start > min(allowed, STRETCH * self.timeout)

    def sleep(self, period: float) -> None:
        t0 = time.monotonic()
        time.sleep(period)
        self.overslept += max(0.0, time.monotonic() - t0 - period - POLL_SLACK)

    def lag(self, seconds: float) -> None:
        self.robot_lag = max(self.robot_lag, seconds)

    def __str__(self) -> str:
        load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
        if self.stalled > 0.1 * self.timeout or self.overload() > 1.0:
            verdict = "the machine stalled or was overloaded"
        else:
            verdict = "no stall of the machine measured"
        return (f"{time.monotonic() - self.start:.1f} s waited for {self.timeout:g} s; {verdict}: polls overslept "
                f"{self.overslept:.1f} s, robot time behind the wall clock by {self.robot_lag:.1f} s; "
                f"load average {load} on {self.cores} cores")


class LocalStack:
    """A hub (``seiko bus``) plus any nodes, each its own process.

    ``realtime``: the ``--realtime`` policy given to the hub, robot and control nodes: ``"off"`` by
    default (ordinary priority: a SCHED_FIFO control node that cannot hold 500 Hz on a slow 2-core
    machine takes a whole core and starves the recorder, the API and the test beside it), ``None``
    for the CLI's own default (SCHED_FIFO); an explicit ``--realtime`` among a node's extra
    arguments wins.
    """

    def __init__(self, log_dir: str | Path | None = None, prefix: str | None = None,
                 realtime: str | None = "off"):
        self.realtime = realtime
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.prefix = prefix or f"seiko_{uuid.uuid4().hex[:8]}"
        self.log_dir = Path(log_dir or tempfile.mkdtemp(prefix="seiko_stack_"))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen] = {}
        self.env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
        self._logs = []
        self.start("bus", "--port", str(self.port), bus=False)
        try:
            self.wait_port(self.port)
        except BaseException:
            self.close()                    # a hub that never listened is not left behind
            raise

    def start(self, node: str, *extra: str, bus: bool = True, name: str | None = None) -> subprocess.Popen:
        """Start ``seiko <node> [bus options] extra…`` as process ``name`` (default: the node)."""
        name = name or node
        argv = [*SEIKO_CLI, node]
        argv += ["--connect", self.endpoint, "--prefix", self.prefix] if bus else ["--prefix", self.prefix]
        if self.realtime is not None and node in REALTIME_NODES:
            argv += ["--realtime", self.realtime]          # before ``extra``: a later --realtime wins
        log = open(self.log_dir / f"{name}.log", "ab")     # noqa: SIM115 - closed in close()
        self._logs.append(log)
        from seiko_teleop.server.live import child_setup
        nice = max(0, os.getpriority(os.PRIO_PROCESS, 0))

        def setup():      # child_setup resets the niceness to 0: keep this process's (``nice -n 10 pytest``)
            child_setup()
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        self.procs[name] = subprocess.Popen(argv + list(extra), stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                            preexec_fn=setup)   # noqa: PLW1509 - sched + prctl only
        return self.procs[name]

    def stop(self, name: str, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
        """Signal process ``name`` and wait for it; returns its exit code."""
        proc = self.procs.pop(name)
        if proc.poll() is None:
            proc.send_signal(sig)
        try:
            return proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            return proc.wait()

    def cpu_waits(self, name: str) -> dict[int, float]:
        """Thread id → s that thread of process ``name`` has spent runnable but waiting for a CPU,
        so far (Linux ``/proc/<pid>/task/*/schedstat``, 2nd field; empty where the kernel does not
        say). Its growth over a window is how much the machine starved that thread in it."""
        out = {}
        for task in Path(f"/proc/{self.procs[name].pid}/task").glob("*"):
            try:
                out[int(task.name)] = int((task / "schedstat").read_text().split()[1]) * 1e-9
            except (OSError, IndexError, ValueError):
                continue
        return out

    def log(self, name: str) -> str:
        path = self.log_dir / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    @staticmethod
    def wait_port(port: int, timeout: float = 20.0) -> None:
        deadline = Deadline(timeout)
        while not deadline.expired():
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    return
            deadline.sleep(0.05)
        raise TimeoutError(f"nothing listens on 127.0.0.1:{port} ({deadline})")

    def client(self) -> Bus:
        """A bus client of the hub with no liveliness token."""
        return Bus("", self.prefix, connect=[self.endpoint])

    def wait_state(self, bus: Bus, predicate=lambda s: True, timeout: float = 30.0) -> dict:
        """The first ``P/control/state`` for which ``predicate(state)`` holds (TimeoutError after
        ``timeout`` s, stretched by the machine's stall: :class:`Deadline`). The robot's lag is the
        wall time since the first state of an epoch minus the simulated time it advanced since."""
        sub = bus.session.declare_subscriber(bus.keys.control_state, zenoh.handlers.RingChannel(1))
        deadline = Deadline(timeout)
        last, first = None, None           # first: (epoch, robot time, wall time) of the epoch's first state
        try:
            while not deadline.expired():
                sample = sub.try_recv()
                if sample is None:
                    deadline.sleep(0.01)
                    continue
                last = json.loads(sample.payload.to_bytes())
                if last.get("time") is not None:
                    if first is None or first[0] != last.get("epoch"):
                        first = (last.get("epoch"), last["time"], time.monotonic())
                    deadline.lag(time.monotonic() - first[2] - (last["time"] - first[1]))
                if predicate(last):
                    return last
        finally:
            sub.undeclare()
        raise TimeoutError(f"no matching control state ({deadline}); last: "
                           f"{ {k: last.get(k) for k in ('robot_link', 'time', 'epoch', 'mode')} if last else None}")

    @staticmethod
    def wait_alive(bus: Bus, *nodes: str, timeout: float = 60.0) -> None:
        """Until every node in ``nodes`` holds its liveliness token (TimeoutError after ``timeout`` s)."""
        deadline = Deadline(timeout)
        while not set(nodes) <= bus.alive(timeout=0.5):
            if deadline.expired():
                raise TimeoutError(f"nodes not alive: {set(nodes) - bus.alive()} ({deadline})")
            deadline.sleep(0.1)

    def close(self, timeout: float = 10.0) -> None:
        """SIGTERM every process at once (the hub last), then wait for each (SIGKILL after ``timeout`` s)."""
        hub = self.procs.pop("bus", None)
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout
        for name in list(self.procs):
            self.stop(name, timeout=max(0.1, deadline - time.monotonic()))
        if hub is not None:
            self.procs["bus"] = hub
            self.stop("bus", timeout=timeout)
        for log in self._logs:
            log.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
