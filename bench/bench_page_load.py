"""The browser's page load beside the 500 Hz loop, for each ``seiko run --realtime`` policy (JSON on stdout).

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_page_load.py [--policies auto fifo nice off] [--runs 1]

Each run starts ``seiko run`` (the browser test's scenario: double support, a wall), opens the UI in
Debian's headless chromium (software WebGL) exactly as ``tests/test_web_e2e.py`` does
(:func:`load_page`), and reports seconds from opening the page to the first control state shown
and to the robot drawn, and over that load: the robot node's periods whose step ended late
(``late_fraction``), those stepped without the previous frame's command, schedule restarts and the
control node's "robot link lost" events. ``auto`` is the default (no ``--realtime``). The stall
probe (``bench/machine.py``) runs before and after, beside the load average.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import test_web_e2e as e2e  # noqa: E402

from bench.machine import machine, stall_probe  # noqa: E402


def one_run(policy: str) -> dict:
    from playwright.sync_api import sync_playwright

    tmp = Path(tempfile.mkdtemp(prefix="page_load_"))
    live = e2e.Live(tmp, realtime=None if policy == "auto" else policy)
    bus = None
    try:
        e2e.wait_for(lambda: live.url or live.proc.poll() is not None, 120)
        bus = e2e.BusReader(live.prefix, live.bus_port)
        e2e.wait_for(lambda: bus.effector("left_hand").get("target") and bus.status(), 120)
        camera = e2e.hand_camera(np.asarray(bus.effector("left_hand")["target"]))
        with sync_playwright() as pw:
            browser = e2e.launch(pw)
            try:
                _, load = e2e.load_page(browser, live, bus, camera, tmp / "loaded.png")
            except Exception as exc:   # noqa: BLE001 - a page that never loads is a result here
                load = {"policy": (live.policy() or "?").split()[0], "failed": f"{type(exc).__name__}: "
                        + str(exc).splitlines()[0][:160], "link_losses": bus.link_losses(0.0)}
            finally:
                browser.close()
        return load
    finally:
        if bus is not None:
            bus.close()
        live.stop()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policies", nargs="+", default=["auto", "fifo", "nice", "off"],
                   choices=("auto", "fifo", "pinned", "nice", "off"))
    p.add_argument("--runs", type=int, default=1, help="runs per policy (interleaved)")
    args = p.parse_args()
    out = {"machine": machine(), "stall_probe_before": stall_probe(), "runs": []}
    for _ in range(args.runs):
        for policy in args.policies:
            load = one_run(policy)
            out["runs"].append({"requested": policy, "load_average": machine()["load_average"], **load})
            print(json.dumps(out["runs"][-1]), file=sys.stderr, flush=True)
    out["stall_probe_after"] = stall_probe()
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
