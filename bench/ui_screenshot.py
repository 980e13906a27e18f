"""A screenshot of the browser UI on a shipped scenario, for the docs (e.g. G1's, docs/ui_g1.png).

    SEIKO_E2E_DPR=1 OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/ui_screenshot.py --scenario g1/wall_push \
        --camera=-0.25,-1.6,0.95,0.12,0.12,0.6 --out docs/ui_g1.png

Starts ``seiko run --scenario NAME`` (the README's command, its default real-time policy), waits
until the scenario's last event is due, opens the UI in Debian's headless chromium exactly as
``tests/test_web_e2e.py`` does, with the camera on the left hand, waits for the robot drawn (a
screenshot that is not blank and has settled) and keeps that screenshot. Prints, as JSON, the
robot the robot node simulates (its start line), the control state's size and contact forces,
the seconds from opening the page to the first state shown and to the robot drawn, and the stall
probe (``bench/machine.py``) before and after.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import test_web_e2e as e2e  # noqa: E402

from bench.machine import machine, stall_probe  # noqa: E402
from seiko_teleop.server.scenario import load_scenario  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", required=True, help="a shipped scenario's name (e.g. g1/wall_push)")
    p.add_argument("--out", type=Path, required=True, help="the PNG to write")
    p.add_argument("--camera", metavar="X,Y,Z,LX,LY,LZ",
                   help="camera position and look-at (m, world; default: the browser test's close-up of the left hand)")
    args = p.parse_args()
    from playwright.sync_api import sync_playwright

    scn = load_scenario(args.scenario)
    last_event = max((e.at for e in scn.events), default=0.0)
    report = {"machine": machine(), "scenario": scn.name, "robot": scn.robot, "probe_before": stall_probe()}
    tmp = Path(tempfile.mkdtemp(prefix="ui_screenshot_"))
    live = e2e.Live(tmp, scenario=args.scenario)
    bus = None
    try:
        e2e.wait_for(lambda: live.url or live.proc.poll() is not None, 120, what="the web URL")
        bus = e2e.BusReader(live.prefix, live.bus_port)
        e2e.wait_for(lambda: ((bus.state() or {}).get("control_time") or 0.0) > last_event + 1.0, 300,
                     what=f"control time past the scenario's last event ({last_event:g} s)")
        state = bus.state()
        report["simulated"] = next((line.strip() for line in live.lines if "simulating" in line), None)
        report["state"] = {"nq": len(state["q_desired"]), "control_time_s": state["control_time"],
                           "contacts": {n: {"phase": c["phase"], "force_desired_n": c["force_desired"],
                                            "force_measured_n": c["force_measured"]}
                                        for n, c in (state.get("contacts") or {}).items()}}
        if args.camera:
            xyz = [float(v) for v in args.camera.split(",")]
            camera = (np.array(xyz[:3]), np.array(xyz[3:6]))
        else:
            camera = e2e.hand_camera(np.asarray(bus.effector("left_hand")["target"]))
        with sync_playwright() as pw:
            browser = e2e.launch(pw)
            try:
                t0 = time.monotonic()
                page, load = e2e.load_page(browser, live, bus, camera, tmp / "loaded.png")
                report["load"] = load
                report["page_s"] = round(time.monotonic() - t0, 1)
            finally:
                browser.close()
        args.out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(tmp / "loaded.png", args.out)
        report["out"] = str(args.out)
    finally:
        if bus is not None:
            bus.close()
        live.stop()
    report["probe_after"] = stall_probe()
    print(json.dumps(report, indent=1, default=str))


if __name__ == "__main__":
    main()
