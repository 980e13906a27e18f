"""The recorder node's memory over a long recording and the cost of its stop (issue 15, item 9).

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_recorder.py [--capture-s 60] [--minutes 10]
        [--commands 9001] [--json OUT.json]

1. **Capture.** A real stack on loopback (hub, robot, control: ``LocalStack``, ``--realtime off``)
   and an operator sending 5 moves/s of ``left_hand`` over the bus (``bench_soak.Operator``); for
   ``--capture-s`` s this process keeps every ``P/control/state``, ``P/robot/truth``,
   ``P/control/events`` and ``P/control/session`` message as received.
2. **Replay**, in a fresh subprocess per case: the captured messages into a
   :class:`server.nodes.recorder.LiveRecorder` writing an ``.rrd`` with the robot meshes, as the
   recorder node does, over and over with their times shifted, for ``--minutes`` simulated minutes,
   as fast as it goes, flushed every 50 samples (the node's 1 s at 50 Hz). Once with Rerun's footer
   (``Recorder(footer=True)``, the default of a file sink) and once without (what the node writes).
   Each simulated minute: the process's RSS and the file's size (MB). At the end: the close, and for
   the footer-less file the repair that gives it its footer (``rerun rrd merge``), timed.
3. **Session scenario**: the captured session's commands repeated up to ``--commands`` (the soak's
   30 minutes at 5 moves/s: 9001), then :meth:`server.session_stream.SessionLog.scenario` and
   ``Scenario.to_yaml`` timed: what the recorder builds and writes at a stop.

The stall probe of :mod:`bench.machine` is printed before and after; the replays are CPU-bound and
their wall times scale with it, their RSS does not.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import machine  # noqa: E402

KINDS = ("state", "truth", "event", "session")
FLUSH_SAMPLES = 50           # the recorder node flushes a file every 1 s of 50 Hz samples at the latest


def rss_mb() -> float:
    for line in Path(f"/proc/{os.getpid()}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def capture(path: Path, seconds: float) -> dict:
    """``seconds`` of the live stream of a real stack, one JSON line ``[kind, message]`` per message."""
    from bench_soak import Operator

    from seiko_teleop.server.nodes.harness import LocalStack

    msgs: list[tuple[str, str]] = []
    with LocalStack() as stack:
        stack.start("robot")
        stack.start("control")
        with stack.client() as bus:
            stack.wait_state(bus, lambda s: s.get("robot_link") == "ok" and (s.get("time") or 0) > 3, timeout=180)
            keys = {"state": bus.keys.control_state, "truth": bus.keys.robot_truth,
                    "event": bus.keys.control_events, "session": bus.keys.control_session}
            subs = [bus.session.declare_subscriber(k, lambda smp, kind=kind: msgs.append(
                (kind, smp.payload.to_bytes().decode()))) for kind, k in keys.items()]
            operator = Operator(bus, 5.0)
            operator.thread.start()
            time.sleep(seconds)
            operator.stop.set()
            operator.thread.join(10.0)
            for sub in subs:
                sub.undeclare()
            state = stack.wait_state(bus)           # the session's start message, sent before the capture
            reply = bus.request(bus.keys.control_session_log, {"session": state["session"], "from": 0, "to": 0},
                                timeout=10.0)
            msgs += [("session", json.dumps(m)) for m in reply["result"]["messages"]]
    with open(path, "w", encoding="utf-8") as f:
        for kind, m in msgs:
            f.write(json.dumps([kind, m]) + "\n")
    return {kind: sum(1 for k, _ in msgs if k == kind) for kind in KINDS} | {"moves_ok": operator.ok}


def load(path: Path) -> list[tuple[str, dict]]:
    return [(k, json.loads(m)) for k, m in (json.loads(line) for line in open(path, encoding="utf-8"))]


def replay(path: Path, minutes: float, footer: bool) -> dict:
    """The captured stream into a file recording for ``minutes`` simulated minutes (this process)."""
    from seiko_teleop.controller import load_robot
    from seiko_teleop.server import rrd_files
    from seiko_teleop.server.nodes.recorder import LiveRecorder
    from seiko_teleop.server.recording import Recorder

    msgs = [(k, m) for k, m in load(path) if k != "session"]
    times = [m["time"] for k, m in msgs if k == "state" and m.get("time") is not None]
    span = times[-1] - times[0] + 0.02                 # s: the next copy follows the last sample
    robot = load_robot()
    out = Path(tempfile.mkdtemp(prefix="bench_recorder_")) / "replay.rrd"
    rec = LiveRecorder(Recorder(out, robot, recording_name="replay", footer=footer), "replay", out)
    rows, t0, copy, flushed = [], time.perf_counter(), 0, 0
    rows.append({"minute": 0, "rss_MB": round(rss_mb(), 1), "file_MB": round(out.stat().st_size / 1e6, 1)})
    while rec.samples < minutes * 60 * 50:
        shift = copy * span
        for kind, m in msgs:
            if m.get("time") is not None:
                m = {**m, "time": m["time"] + shift}
            getattr(rec, f"log_{kind}")(m)
            if kind == "state" and rec.samples - flushed >= FLUSH_SAMPLES:
                rec.recorder.flush()
                flushed = rec.samples
                if rec.samples % 3000 == 0:             # a simulated minute of 50 Hz samples
                    rows.append({"minute": rec.samples // 3000, "rss_MB": round(rss_mb(), 1),
                                 "file_MB": round(out.stat().st_size / 1e6, 1),
                                 "wall_s": round(time.perf_counter() - t0, 1)})
        copy += 1
    t = time.perf_counter()
    rec.recorder.close()
    result = {"footer": footer, "rows": rows, "close_s": round(time.perf_counter() - t, 2),
              "rss_after_close_MB": round(rss_mb(), 1), "file_MB": round(out.stat().st_size / 1e6, 1)}
    if not footer:
        t = time.perf_counter()
        result["repaired"] = rrd_files.repair(out)
        result["repair_s"] = round(time.perf_counter() - t, 2)
    out.unlink()
    return result


def session_scenario(path: Path, commands: int) -> dict:
    """SessionLog.scenario and to_yaml for ``commands`` commands made of the captured ones."""
    from seiko_teleop.controller import load_robot
    from seiko_teleop.server.messages import SessionMessage
    from seiko_teleop.server.scenario import RobotInfo
    from seiko_teleop.server.session_stream import SessionLog

    sess = [m for k, m in load(path) if k == "session"]
    start = next(m for m in sess if m["seq"] == 0)
    cmds = sorted((m for m in sess if m["seq"] > 0), key=lambda m: m["seq"])
    info = RobotInfo.from_robot(load_robot())
    log = SessionLog(start["epoch"], start["session"])
    log.add(SessionMessage.model_validate(start))
    for i in range(commands):
        log.add(SessionMessage.model_validate({**cmds[i % len(cmds)], "seq": i + 1, "at": 0.2 * (i + 1)}))
    t = time.perf_counter()
    scn = log.scenario("bench", 0.2 * commands + 1.0, info)
    t_scn = time.perf_counter() - t
    t = time.perf_counter()
    text = scn.to_yaml()
    return {"commands": commands, "scenario_s": round(t_scn, 2), "to_yaml_s": round(time.perf_counter() - t, 2),
            "yaml_MB": round(len(text) / 1e6, 2)}


def slope(rows: list[dict]) -> float:
    """MB per simulated minute from minute 1 on (least squares)."""
    import numpy as np

    pts = [(r["minute"], r["rss_MB"]) for r in rows if r["minute"] >= 1]
    t, v = np.array(pts).T
    return round(float(np.polyfit(t, v, 1)[0]), 2)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--capture-s", type=float, default=60.0, help="seconds of the live stream to capture")
    p.add_argument("--minutes", type=float, default=10.0, help="simulated minutes per replay")
    p.add_argument("--commands", type=int, default=9001, help="commands of the timed session scenario")
    p.add_argument("--json", type=Path, help="also write every number here")
    p.add_argument("--replay", type=Path, help=argparse.SUPPRESS)        # internal: one replay, JSON on stdout
    p.add_argument("--no-footer", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.replay is not None:
        print(json.dumps(replay(args.replay, args.minutes, footer=not args.no_footer)))
        return 0
    probe_before = machine.stall_probe()
    with tempfile.TemporaryDirectory() as tmp:
        cap = Path(tmp) / "capture.jsonl"
        counts = capture(cap, args.capture_s)
        print(f"captured {args.capture_s:g} s: {counts}", flush=True)
        replays = []
        for footer in (True, False):
            cmd = [sys.executable, __file__, "--replay", str(cap), "--minutes", str(args.minutes)]
            done = subprocess.run(cmd + ([] if footer else ["--no-footer"]), capture_output=True, text=True,
                                  check=True)
            replays.append(json.loads(done.stdout.strip().splitlines()[-1]))
        scenario = session_scenario(cap, args.commands)
    probe_after = machine.stall_probe()
    with_f, without = replays
    print(f"\n{'sim min':>7} {'RSS with footer':>16} {'RSS without':>12} {'file MB':>8}")
    for a, b in zip(with_f["rows"], without["rows"], strict=False):
        print(f"{a['minute']:>7} {a['rss_MB']:>16.1f} {b['rss_MB']:>12.1f} {a['file_MB']:>8.1f}")
    print(f"\nRSS slope from minute 1: with footer {slope(with_f['rows'])} MB/min, without {slope(without['rows'])}"
          f" MB/min; close {with_f['close_s']} s / {without['close_s']} s; RSS after close "
          f"{with_f['rss_after_close_MB']} / {without['rss_after_close_MB']} MB")
    print(f"footer added to the {without['file_MB']} MB file: {without.get('repaired')} in {without.get('repair_s')} s")
    print(f"session scenario of {scenario['commands']} commands: built and checked in {scenario['scenario_s']} s, "
          f"YAML ({scenario['yaml_MB']} MB) in {scenario['to_yaml_s']} s")
    print(f"stall probe before: {probe_before}\nstall probe after:  {probe_after}")
    if args.json:
        args.json.write_text(json.dumps({"machine": machine.machine(), "capture": counts, "replays": replays,
                                         "slope_MB_per_min": [slope(with_f["rows"]), slope(without["rows"])],
                                         "session_scenario": scenario, "stall_probe_before": probe_before,
                                         "stall_probe_after": probe_after}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
