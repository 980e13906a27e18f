"""Soak benchmark of the live service (issue 15, item 9): does any node grow over a long session?

    OPENBLAS_NUM_THREADS=1 nice -n 19 .venv/bin/python bench/bench_soak.py [--minutes 30] [--rate 5] [--web]

Starts a hub, the robot and control nodes and the recorder (recording to a file for the whole run),
plus the web UI node with ``--web``; waits for a standing robot, then for ``--minutes`` sends
scripted operator commands at a steady ``--rate`` (moves of ``left_hand``, 3 cm up and down in
turn, over the bus like the API node does) and once a minute records

- the resident set size (``VmRSS``, MB) of every node process;
- the control loop over that minute (``P/control/stats?last=N``, N = the ticks of the minute):
  ticks, ``tick_ms_p99`` (``ControlPipeline.tick``), ``loop_ms_p99`` (frame in → command out) and
  the late periods (loop time over the 2 ms period, ``window_misses``);
- the commands accepted and refused in that minute, the load average.

At the end: a table, each node's growth after the warm-up (``--warmup`` minutes; RSS at the last
minute against the RSS at the end of the warm-up, percent, and the least-squares slope in MB/min),
the session scenario the recorder writes at the stop of its recording (``P/recorder/request`` stop:
events, seq ranges missing, messages asked again; built by the recorder from ``P/control/session``,
not by the control node) and the stall probe
of :mod:`bench.machine` before and after (the machine is shared: timings beside a large
``lost_fraction`` are low). ``--json PATH`` also writes every number.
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
sys.path.insert(0, str(Path(__file__).resolve().parent))

import machine  # noqa: E402

from seiko_teleop.server.live import web_available  # noqa: E402
from seiko_teleop.server.nodes.harness import LocalStack, free_port  # noqa: E402
from seiko_teleop.server.nodes.state import STATS_WINDOW  # noqa: E402


def rss_mb(pid: int) -> float | None:
    """Resident set size of a process (MB), None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


class Operator:
    """Moves of ``effector`` at ``rate`` commands/s on a thread: 3 cm up, then 3 cm down, …"""

    def __init__(self, bus, rate: float, effector: str = "left_hand"):
        self.bus, self.period, self.effector = bus, 1.0 / rate, effector
        self.ok = self.refused = 0
        self.refusals: list = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="operator", daemon=True)

    def _run(self) -> None:
        k, next_t = 0, time.monotonic()
        while not self.stop.is_set():
            dz = 0.03 if k % 2 == 0 else -0.03
            reply = self.bus.request(self.bus.keys.control_command,
                                     {"type": "move", "effector": self.effector, "delta": [0.0, 0.0, dz]}, timeout=5.0)
            if reply and reply.get("ok"):
                self.ok += 1
            else:
                self.refused += 1
                if len(self.refusals) < 5:
                    self.refusals.append(reply)
            k += 1
            next_t += self.period
            self.stop.wait(max(0.0, next_t - time.monotonic()))


def growth(minutes: list[float], values: list[float | None], warmup: float) -> dict:
    """RSS growth after ``warmup`` minutes: percent (last vs first sample at or after the warm-up)
    and the least-squares slope (MB/min)."""
    pts = [(m, v) for m, v in zip(minutes, values, strict=True) if m >= warmup - 1e-9 and v is not None]
    if len(pts) < 2:
        return {"percent": None, "MB_per_min": None}
    t, v = np.array(pts).T
    return {"from_MB": round(float(v[0]), 1), "to_MB": round(float(v[-1]), 1),
            "percent": round(float(100.0 * (v[-1] - v[0]) / v[0]), 2),
            "MB_per_min": round(float(np.polyfit(t, v, 1)[0]), 3)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="soak benchmark of the live service (RSS per node per minute)")
    p.add_argument("--minutes", type=float, default=30.0, help="soak length after the start, min")
    p.add_argument("--warmup", type=float, default=2.0, help="minutes left out of the growth figure")
    p.add_argument("--rate", type=float, default=5.0, help="operator commands per second (moves of left_hand)")
    p.add_argument("--web", action="store_true", help="also start the web UI node")
    p.add_argument("--realtime", choices=("fifo", "nice", "off"), default="off",
                   help="scheduling of the hub, robot and control nodes (default off: a shared machine)")
    p.add_argument("--json", type=Path, help="also write the numbers to this file")
    args = p.parse_args(argv)
    probe_before = machine.stall_probe()
    work = Path(tempfile.mkdtemp(prefix="bench_soak_"))
    rows = []
    with LocalStack(work / "logs", realtime=args.realtime) as stack:
        stack.start("robot")
        stack.start("control")
        stack.start("recorder", "--recordings-dir", str(work / "rec"), "--record", str(work / "rec" / "soak.rrd"))
        web = args.web and web_available()
        if web:
            stack.start("web", "--port", str(free_port()))
        nodes = ["robot", "control", "recorder"] + (["web"] if web else [])
        stats_key = None
        with stack.client() as bus:
            stats_key = f"{bus.keys.prefix}/control/stats"
            stack.wait_state(bus, lambda s: s["robot_link"] == "ok" and (s["time"] or 0) > 3.0, timeout=300)
            stack.wait_alive(bus, *nodes, timeout=120)
            operator = Operator(bus, args.rate)
            operator.thread.start()
            t0 = time.monotonic()
            last = bus.request(stats_key, timeout=10.0) or {}
            ok0 = refused0 = 0
            minute = 0
            print(f"soak: {args.minutes:g} min, {args.rate:g} moves/s, nodes {', '.join(nodes)}, work dir {work}",
                  flush=True)
            while minute < args.minutes:
                minute += 1
                time.sleep(max(0.0, t0 + 60.0 * minute - time.monotonic()))
                rss = {n: rss_mb(stack.procs[n].pid) for n in nodes}
                now = bus.request(stats_key, timeout=10.0) or {}
                ticks = now.get("ticks", 0) - last.get("ticks", 0)
                window = bus.request(f"{stats_key}?last={max(1, min(ticks, STATS_WINDOW))}", timeout=10.0) or {}
                row = {"minute": minute, "rss_MB": rss, "ticks": ticks,
                       "tick_ms_p99": window.get("tick_ms_p99"), "loop_ms_p99": window.get("loop_ms_p99"),
                       "late_periods": now.get("deadline_misses", 0) - last.get("deadline_misses", 0),
                       "tick_errors": now.get("tick_errors"), "link": now.get("link"),
                       "commands_ok": operator.ok - ok0, "commands_refused": operator.refused - refused0,
                       "load_average_1min": round(os.getloadavg()[0], 2)}
                ok0, refused0, last = operator.ok, operator.refused, now
                rows.append(row)
                print(json.dumps(row), flush=True)
            operator.stop.set()
            operator.thread.join(10.0)
            seq = (stack.wait_state(bus) or {}).get("session_seq")
            t_stop = time.perf_counter()
            stop = bus.request(bus.keys.recorder_request, {"action": "stop"}, timeout=60.0) or {}
            command_log = {k: (stop.get("result") or {}).get(k) for k in
                           ("scenario_events", "scenario_missing", "scenario_recovered", "bytes", "footer")}
            command_log.update(control_session_seq=seq, stop_s=round(time.perf_counter() - t_stop, 2))
            if not stop.get("ok"):
                command_log["error"] = stop.get("error") or "no reply within 60 s"
            refusals = operator.refusals
    probe_after = machine.stall_probe()
    minutes = [r["minute"] for r in rows]
    result = {"machine": machine.machine(), "stall_probe_before": probe_before, "stall_probe_after": probe_after,
              "minutes": args.minutes, "warmup_min": args.warmup, "rate_hz": args.rate, "web_ui": web,
              "realtime": args.realtime, "rows": rows, "command_log": command_log, "refusals": refusals,
              "growth": {n: growth(minutes, [r["rss_MB"][n] for r in rows], args.warmup) for n in nodes}}
    head = f"{'min':>4} " + " ".join(f"{n + ' MB':>12}" for n in nodes) + \
        f" {'ticks':>7} {'tick p99':>9} {'loop p99':>9} {'late':>6} {'cmds':>6} {'refused':>7} {'load':>5}"
    print("\n" + head)
    for r in rows:
        print(f"{r['minute']:>4} " + " ".join(f"{r['rss_MB'][n] or float('nan'):>12.1f}" for n in nodes) +
              f" {r['ticks']:>7} {r['tick_ms_p99'] or float('nan'):>9.3f} {r['loop_ms_p99'] or float('nan'):>9.3f} "
              f"{r['late_periods']:>6} {r['commands_ok']:>6} {r['commands_refused']:>7} {r['load_average_1min']:>5}")
    print(f"\ngrowth after {args.warmup:g} min of warm-up: " +
          "; ".join(f"{n} {g['percent']}% ({g['MB_per_min']} MB/min)" for n, g in result["growth"].items()))
    print(f"session scenario (recorder stop): {command_log}")
    print(f"stall probe before: {probe_before}\nstall probe after:  {probe_after}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
