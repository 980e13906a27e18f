"""Start live-service nodes as real processes on loopback (tests and ``bench/bench_live.py``).

>>> with LocalStack() as stack:            # a hub on a free port and a private key prefix
...     stack.start("robot"); stack.start("control")
...     with stack.client() as bus:        # a plain Zenoh client of the hub (server.bus.Bus)
...         state = stack.wait_state(bus, lambda s: s["robot_link"] == "ok")

Each node runs ``python -m server.cli <node> --connect tcp/127.0.0.1:<port> --prefix <prefix>``;
its stdout/stderr go to ``<log_dir>/<node>.log``.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import zenoh

from server.bus import Bus


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LocalStack:
    """A hub (``seiko bus``) plus any nodes, each its own process."""

    def __init__(self, log_dir: str | Path | None = None, prefix: str | None = None):
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.prefix = prefix or f"seiko_{uuid.uuid4().hex[:8]}"
        self.log_dir = Path(log_dir or tempfile.mkdtemp(prefix="seiko_stack_"))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen] = {}
        self.env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
        self._logs = []
        self.start("bus", "--port", str(self.port), bus=False)
        self.wait_port(self.port)

    def start(self, node: str, *extra: str, bus: bool = True, name: str | None = None) -> subprocess.Popen:
        """Start ``seiko <node> [bus options] extra…`` as process ``name`` (default: the node)."""
        name = name or node
        argv = [sys.executable, "-m", "server.cli", node]
        argv += ["--connect", self.endpoint, "--prefix", self.prefix] if bus else ["--prefix", self.prefix]
        log = open(self.log_dir / f"{name}.log", "ab")     # noqa: SIM115 - closed in close()
        self._logs.append(log)
        from server.live import child_setup
        self.procs[name] = subprocess.Popen(argv + list(extra), stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                            preexec_fn=child_setup)   # noqa: PLW1509 - sched + prctl only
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

    def log(self, name: str) -> str:
        path = self.log_dir / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    @staticmethod
    def wait_port(port: int, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    return
            time.sleep(0.05)
        raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout} s")

    def client(self) -> Bus:
        """A bus client of the hub with no liveliness token."""
        return Bus("", self.prefix, connect=[self.endpoint])

    def wait_state(self, bus: Bus, predicate=lambda s: True, timeout: float = 30.0) -> dict:
        """The first ``P/control/state`` for which ``predicate(state)`` holds (TimeoutError after ``timeout`` s)."""
        sub = bus.session.declare_subscriber(bus.keys.control_state, zenoh.handlers.RingChannel(1))
        deadline = time.monotonic() + timeout
        last = None
        try:
            while time.monotonic() < deadline:
                sample = sub.try_recv()
                if sample is None:
                    time.sleep(0.01)
                    continue
                last = json.loads(sample.payload.to_bytes())
                if predicate(last):
                    return last
        finally:
            sub.undeclare()
        raise TimeoutError(f"no matching control state within {timeout} s; last: "
                           f"{ {k: last.get(k) for k in ('robot_link', 'time', 'mode')} if last else None}")

    @staticmethod
    def wait_alive(bus: Bus, *nodes: str, timeout: float = 60.0) -> None:
        """Until every node in ``nodes`` holds its liveliness token (TimeoutError after ``timeout`` s)."""
        deadline = time.monotonic() + timeout
        while not set(nodes) <= bus.alive(timeout=0.5):
            if time.monotonic() > deadline:
                raise TimeoutError(f"nodes not alive after {timeout} s: {set(nodes) - bus.alive()}")
            time.sleep(0.1)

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
