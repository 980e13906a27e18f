"""Real-time factor of whole closed-loop scenarios, headless (no recording); JSON out.

Lockstep: physics at 1 kHz (MuJoCo), control at 500 Hz (estimation, retargeting, SEIKO Controller),
as fast as the machine allows. RTF = simulated time / wall time; the target is ≥ 3. A 2 s stall
probe before and after (``machine.stall_probe``) tells how much of the run a shared VM took away.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_closed_loop.py [SCENARIO ...] [--mode seiko]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402

from machine import machine, stall_probe  # noqa: E402

from seiko_teleop.controller import load_robot  # noqa: E402
from seiko_teleop.server.runner import ScenarioRunner  # noqa: E402
from seiko_teleop.server.scenario import load_scenario  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("scenarios", nargs="*", default=["inconsistent_reference", "wall_push"])
    p.add_argument("--mode", default="seiko")
    p.add_argument("--robot", help="run the scenarios on this robot (default: each scenario's)")
    args = p.parse_args()
    out = {"machine": machine(), "stalls_before": stall_probe()}
    for name in args.scenarios:
        scenario = load_scenario(name, robot=args.robot).with_controller(args.mode)
        m = ScenarioRunner(scenario, robot=load_robot(scenario.robot)).run()
        t = m["timing_ms"]
        out[name] = {"sim_time_s": m["sim_time_s"], "wall_time_s": round(m["wall_time_s"], 2),
                     "realtime_factor": round(m["realtime_factor"], 2), "fell": m["fell"],
                     "tick_ms": {k: round(v, 3) for k, v in t["tick"].items()},
                     "retargeting_ms": {k: round(v, 3) for k, v in t["retargeting"].items()},
                     "controller_ms": {k: round(v, 3) for k, v in t["controller"].items()}}
    out["stalls_after"] = stall_probe()
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
