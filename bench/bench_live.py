"""Benchmark of the live service: real processes on loopback, 500 Hz, a recorder and the UI attached.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_live.py [--duration 30] [--commands 100] [--no-web]

Starts a hub, the robot and control nodes, the recorder (recording to a file for the whole run) and
the web UI node when the ``web`` package is importable; waits for a settled standing robot, then for
``--duration`` s measures

- the control loop (``P/control/stats?last=N``): ``ControlPipeline.tick`` p50/p99/max, its split
  into retargeting and controller, the frame-in → command-out loop time, and the ticks whose loop
  time exceeded the 2 ms period;
- the robot node (``P/robot/status`` at the start and the end): periods stepped, periods whose work
  ended after their deadline, periods that started without the command answering the previous
  frame (``late commands``), schedule restarts after stalls > 50 ms, the achieved rate;
- bus throughput of the sensor, command and state streams (messages/s, MB/s), counted by a client;
- command-to-state latency: ``--commands`` push-force changes on ``left_foot`` (430 ↔ 420 N), each
  timed from sending the query to the first ``P/control/state`` that shows the new value, plus the
  query → reply round trip;
- CPU seconds used by each node process, the machine's load average (the machine is shared) and its
  noise floor: how late a SCHED_FIFO process that does nothing but sleep to 2 ms deadlines wakes up.

Prints one JSON document.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from seiko_teleop.server.live import web_available  # noqa: E402
from seiko_teleop.server.nodes.harness import LocalStack, free_port  # noqa: E402


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (s), from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Counter:
    """Messages and bytes per key, counted in the Zenoh callback (copy-free)."""

    def __init__(self, bus, keys):
        self.n = {k: 0 for k in keys}
        self.bytes = {k: 0 for k in keys}

        def make(k):
            def cb(sample):
                self.n[k] += 1
                self.bytes[k] += len(sample.payload)
            return cb
        self.subs = [bus.session.declare_subscriber(k, make(k)) for k in keys]

    def close(self):
        for s in self.subs:
            s.undeclare()


SLEEPER = """
import os, sys, time, json
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
except OSError:
    pass
dt, end = 0.002, time.perf_counter() + float(sys.argv[1])
t0, k, late = time.perf_counter(), 0, []
while time.perf_counter() < end:
    d = t0 + (k + 1) * dt
    p = d - time.perf_counter()
    if p > 0:
        time.sleep(p)
    late.append(time.perf_counter() - d)
    k += 1
    if late[-1] > dt / 2:
        t0, k = time.perf_counter(), 0
late.sort()
n = len(late)
print(json.dumps({"periods": n, "late_over_2ms_percent": 100 * sum(x > dt for x in late) / n,
                  "late_ms_p50": 1e3 * late[n // 2], "late_ms_p99": 1e3 * late[int(0.99 * n)],
                  "late_ms_max": 1e3 * late[-1]}))
"""


def noise_floor(seconds: float):
    """A process that only sleeps to 2 ms deadlines (SCHED_FIFO 10): how late this machine wakes it."""
    import subprocess
    return subprocess.Popen([sys.executable, "-c", SLEEPER, str(seconds)], stdout=subprocess.PIPE, text=True)


def latency(bus, n: int) -> dict:
    """Command → state and command → reply times (ms) over ``n`` push-force changes."""
    seen = {"value": None, "t": 0.0}
    cond = threading.Condition()

    def on_state(sample):
        value = json.loads(sample.payload.to_bytes())["contacts"]["left_foot"]["push_force"]
        with cond:
            seen["value"], seen["t"] = value, time.perf_counter()
            cond.notify_all()
    sub = bus.session.declare_subscriber(bus.keys.control_state, on_state)
    to_state, to_reply, refused, refusals = [], [], 0, []
    try:
        for i in range(n):
            value = 430.0 if i % 2 == 0 else 420.0
            t0 = time.perf_counter()
            reply = bus.request(bus.keys.control_command, {"type": "push", "effector": "left_foot",
                                                          "normal_force": value}, timeout=5.0)
            t_reply = time.perf_counter()
            if not (reply and reply.get("ok")):
                refused += 1
                if len(refusals) < 5:
                    refusals.append(reply if reply is not None else f"no reply within 5 s (after {t_reply - t0:.3f} s)")
                time.sleep(0.1)
                continue
            with cond:
                cond.wait_for(lambda v=value: seen["value"] == v, timeout=2.0)
                t_state = seen["t"] if seen["value"] == value else float("nan")
            to_reply.append(t_reply - t0)
            to_state.append(t_state - t0)
            time.sleep(0.05)
        bus.request(bus.keys.control_command, {"type": "push", "effector": "left_foot", "normal_force": None})
    finally:
        sub.undeclare()
    s, r = np.array(to_state) * 1e3, np.array(to_reply) * 1e3
    s = s[np.isfinite(s)]
    return {"commands": n, "refused_or_unanswered": refused, "refusals": refusals,
            "state_ms_median": float(np.median(s)), "state_ms_p95": float(np.percentile(s, 95)),
            "state_ms_max": float(s.max()),
            "reply_ms_median": float(np.median(r)), "reply_ms_p95": float(np.percentile(r, 95))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="live service benchmark (JSON on stdout)")
    p.add_argument("--duration", type=float, default=30.0, help="measurement window, s")
    p.add_argument("--commands", type=int, default=100, help="push-force changes timed for the latency")
    p.add_argument("--no-web", action="store_true", help="do not start the web UI node")
    p.add_argument("--realtime", choices=("fifo", "nice", "off"), default="fifo")
    p.add_argument("--client-realtime", choices=("fifo", "nice", "off"), default="fifo",
                   help="scheduling of this measuring client (it stands for a front end)")
    args = p.parse_args(argv)
    from seiko_teleop.server.live import realtime_process
    realtime_process(args.client_realtime)
    load0 = os.getloadavg()
    work = Path(tempfile.mkdtemp(prefix="bench_live_"))
    with LocalStack(work, realtime=args.realtime) as stack:
        stack.start("robot", "--realtime", args.realtime)
        stack.start("control", "--realtime", args.realtime)
        stack.start("recorder", "--recordings-dir", str(work / "rec"), "--record", str(work / "rec" / "bench.rrd"))
        web = web_available() and not args.no_web
        if web:
            stack.start("web", "--port", str(free_port()))
        with stack.client() as bus:
            stack.wait_state(bus, lambda s: s["robot_link"] == "ok" and (s["time"] or 0) > 3.0, timeout=120)
            nodes = ["robot", "control", "recorder"] + (["web"] if web else [])
            stack.wait_alive(bus, *nodes, timeout=120)
            time.sleep(2.0)
            status0 = _latest(bus, bus.keys.robot_status)
            cpu0 = {n: cpu_seconds(stack.procs[n].pid) for n in nodes}
            control0 = bus.request(f"{bus.keys.prefix}/control/stats")
            keys = [bus.keys.robot_sensors, bus.keys.robot_commands, bus.keys.control_state]
            counter = Counter(bus, keys)
            floor = noise_floor(args.duration)
            t0 = time.monotonic()
            time.sleep(args.duration)
            wall = time.monotonic() - t0
            counter.close()
            floor_result = json.loads(floor.communicate(timeout=30)[0])
            cpu1 = {n: cpu_seconds(stack.procs[n].pid) for n in nodes}
            status1 = _latest(bus, bus.keys.robot_status)
            control1 = bus.request(f"{bus.keys.prefix}/control/stats")
            ticks = control1["ticks"] - control0["ticks"]
            window = bus.request(f"{bus.keys.prefix}/control/stats?last={max(1, ticks)}")
            lat = latency(bus, args.commands)
    load1 = os.getloadavg()
    robot_ticks = status1["ticks"] - status0["ticks"]
    result = {
        "machine": {"cpus": os.cpu_count(), "load_average_before": load0, "load_average_after": load1,
                    "fifo_sleeper_500hz": floor_result},
        "window_s": wall, "web_ui": web, "recorder": True,
        "control": {"ticks": ticks, "rate_hz": ticks / wall,
                    "loop_over_2ms": control1["deadline_misses"] - control0["deadline_misses"],
                    "loop_over_2ms_percent": 100.0 * (control1["deadline_misses"] - control0["deadline_misses"])
                    / max(1, ticks),
                    **{k: window[k] for k in window if k.endswith(("_p50", "_p99", "_max"))}},
        "robot": {"periods": robot_ticks, "rate_hz": robot_ticks / wall,
                  "deadline_misses": status1["deadline_misses"] - status0["deadline_misses"],
                  "deadline_miss_percent": 100.0 * (status1["deadline_misses"] - status0["deadline_misses"])
                  / max(1, robot_ticks),
                  "late_commands": status1["late_commands"] - status0["late_commands"],
                  "late_command_percent": 100.0 * (status1["late_commands"] - status0["late_commands"])
                  / max(1, robot_ticks),
                  "resyncs": status1["resyncs"] - status0["resyncs"],
                  "work_ms_p50": status1["work_ms_p50"], "work_ms_p99": status1["work_ms_p99"],
                  "jitter_ms_p99": status1["jitter_ms_p99"]},
        "throughput": {k.rsplit("/", 2)[-2] + "/" + k.rsplit("/", 1)[-1]:
                       {"messages_per_s": counter.n[k] / wall, "MB_per_s": counter.bytes[k] / wall / 1e6,
                        "bytes_per_message": counter.bytes[k] / max(1, counter.n[k])} for k in keys},
        "latency": lat,
        "cpu_percent_of_one_core": {n: 100.0 * (cpu1[n] - cpu0[n]) / wall for n in nodes},
    }
    print(json.dumps(result, indent=2))
    return 0


def _latest(bus, key: str, timeout: float = 3.0) -> dict:
    """The next message on a JSON stream."""
    import zenoh
    sub = bus.session.declare_subscriber(key, zenoh.handlers.RingChannel(1))
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is not None:
                return json.loads(sample.payload.to_bytes())
            time.sleep(0.01)
    finally:
        sub.undeclare()
    raise TimeoutError(f"nothing on {key}")


if __name__ == "__main__":
    sys.exit(main())
