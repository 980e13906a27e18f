"""How long `seiko run` takes to start: from the command to a robot the control node commands.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_startup.py [--repeats 3]

Each repeat starts ``seiko run`` (its own free ports and bus prefix, ``--realtime off``, the web UI
node when it is installed, as ``seiko run`` does) and polls ``GET /api/health`` every 50 ms until it
reports ``ok`` with the robot, control, recorder and API nodes up and ``robot_link`` ``ok``: the
control node has received sensor frames and commands the robot. It then stops the stack (SIGTERM)
and waits for it to exit. Prints one JSON document: the seconds of each start, their median and
maximum, and the machine's stall probe (issue 18: a second start no slower than before the numba
kernels; the first start after a fresh install may compile them, which ``make setup`` does
beforehand).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import machine  # noqa: E402

from seiko_teleop.server import SEIKO_CLI
from seiko_teleop.server.live import web_available  # noqa: E402
from seiko_teleop.server.nodes.harness import api_health, free_port  # noqa: E402

NODES = {"robot", "control", "recorder", "api"}


def one_start(timeout: float) -> float:
    """s from ``Popen`` to a health reply with every node up and the robot link ok."""
    api_port = free_port()
    args = [*SEIKO_CLI, "run", "--bus-port", str(free_port()), "--api-port", str(api_port),
            "--web-port", str(free_port()), "--prefix", f"start{os.getpid()}_{time.monotonic_ns()}",
            "--rerun-grpc-port", str(free_port()), "--rerun-web-port", str(free_port()), "--realtime", "off"]
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    with tempfile.TemporaryDirectory() as tmp:
        args += ["--recordings-dir", tmp]
        t0 = time.monotonic()
        proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                                start_new_session=True)
        try:
            while time.monotonic() - t0 < timeout:
                h = api_health(api_port, timeout=2.0)
                if h and h.get("ok") and NODES <= set(h.get("nodes", ())) and h.get("robot_link") == "ok":
                    return time.monotonic() - t0
                if proc.poll() is not None:
                    raise RuntimeError(f"seiko run exited with code {proc.returncode} before it was up")
                time.sleep(0.05)
            raise TimeoutError(f"seiko run not up after {timeout:g} s")
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=180.0, help="s per start")
    args = ap.parse_args()
    probe = machine.stall_probe()
    starts = [round(one_start(args.timeout), 2) for _ in range(args.repeats)]
    ordered = sorted(starts)
    print(json.dumps({"starts_s": starts, "median_s": ordered[len(ordered) // 2], "max_s": ordered[-1],
                      "web": web_available(), "stall_probe_before": probe, "stall_probe_after": machine.stall_probe(),
                      "load_average": os.getloadavg()}, indent=1))


if __name__ == "__main__":
    main()
