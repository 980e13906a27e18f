"""Whole closed-loop runs of two builds of the tick, compared (issue 18: "every paper scenario keeps
its outcome and its measured forces stay within 0.5 N of the NumPy path's, RMS over the run").

Run it once per checkout, as its working directory: it imports the project from there
(``bench/checkout.py``: the ``seiko_teleop`` namespace mapped onto that checkout's folders, whichever
environment's interpreter runs it); then compare the two directories::

    cd OLD_TREE && OLD_TREE/.venv/bin/python NEW_TREE/bench/compare_tick_paths.py save /tmp/ticks_old
    cd NEW_TREE && .venv/bin/python bench/compare_tick_paths.py save /tmp/ticks_new
    .venv/bin/python bench/compare_tick_paths.py compare /tmp/ticks_old /tmp/ticks_new

``save`` runs each scenario in its own file's controller mode (headless lockstep, no recording) and
writes ``SCENARIO.npz`` (measured and desired wrenches per tick, N and N·m in the contact frames,
and the fall) plus the wall time per tick. ``compare`` prints, per scenario and effector in
contact, the RMS over the run of the difference of the measured forces (N, the 3 force components)
and of the desired ones, and whether the fall outcome is the same, as JSON with the machine's stall
probe; it exits 1 when an outcome differs or an RMS exceeds ``--tolerance`` (N).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from checkout import use_checkout  # noqa: E402

use_checkout(os.getcwd())                 # the checkout being measured (see the docstring)

PAPER_CLOSED_LOOP = ("wall_push", "contact_switch", "hand_support_disturbance", "far_reach_payload",
                     "inconsistent_reference", "torso_pushes", "step_up")


def save(out: Path, scenarios: list[str]) -> None:
    from seiko_teleop.server.runner import ScenarioRunner

    out.mkdir(parents=True, exist_ok=True)
    for name in scenarios:
        runner = ScenarioRunner(name, meshes=False)
        t0 = time.perf_counter()
        metrics = runner.run()
        wall = time.perf_counter() - t0
        ticks = runner.tick
        slices = runner.pipeline.control.slices
        np.savez(out / f"{name.replace('/', '_')}.npz", measured=runner.measured_log[:ticks],
                 desired=runner.desired_log[:ticks], fell=bool(metrics.get("fell")),
                 effectors=np.array(list(slices)), starts=np.array([s.start for s in slices.values()]),
                 stops=np.array([s.stop for s in slices.values()]))
        print(json.dumps({"scenario": name, "ticks": ticks, "fell": bool(metrics.get("fell")),
                          "wall_s": round(wall, 2), "us_per_tick": round(wall / max(ticks, 1) * 1e6)}), flush=True)


def _force_rms(a: np.ndarray, b: np.ndarray) -> float:
    """N: RMS over the ticks of the norm of the force difference (first 3 wrench components)."""
    return float(np.sqrt(np.mean(np.sum((a[:, :3] - b[:, :3]) ** 2, axis=1))))


def compare(old: Path, new: Path, tolerance: float) -> int:
    import machine

    rows, bad = [], False
    for f in sorted(old.glob("*.npz")):
        a, b = np.load(f), np.load(new / f.name)
        n = min(len(a["measured"]), len(b["measured"]))
        row = {"scenario": f.stem, "ticks": [len(a["measured"]), len(b["measured"])],
               "fell": [bool(a["fell"]), bool(b["fell"])], "effectors": {}}
        bad |= row["fell"][0] != row["fell"][1]
        for name, lo, hi in zip(a["effectors"], a["starts"], a["stops"]):
            ma, mb = a["measured"][:n, lo:hi], b["measured"][:n, lo:hi]
            if not np.any(ma[:, :3]) and not np.any(mb[:, :3]):
                continue                                       # never in contact in either run
            rms_m = _force_rms(ma, mb)
            rms_d = _force_rms(a["desired"][:n, lo:hi], b["desired"][:n, lo:hi])
            row["effectors"][str(name)] = {"measured_rms_N": round(rms_m, 4), "desired_rms_N": round(rms_d, 4),
                                           "measured_max_N": round(float(np.abs(ma[:, :3] - mb[:, :3]).max()), 4)}
            bad |= rms_m > tolerance
        rows.append(row)
    print(json.dumps({"tolerance_N": tolerance, "runs": rows, "stall_probe": machine.stall_probe()}, indent=1))
    return 1 if bad else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("save")
    s.add_argument("out", type=Path)
    s.add_argument("scenarios", nargs="*", default=list(PAPER_CLOSED_LOOP))
    c = sub.add_parser("compare")
    c.add_argument("old", type=Path)
    c.add_argument("new", type=Path)
    c.add_argument("--tolerance", type=float, default=0.5, help="N, RMS of the measured-force difference")
    args = ap.parse_args()
    if args.cmd == "save":
        save(args.out, args.scenarios)
        return 0
    return compare(args.old, args.new, args.tolerance)


if __name__ == "__main__":
    sys.exit(main())
