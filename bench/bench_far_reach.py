"""Fig. 6 with the paper's numbers (issue 12): the far reach holding 9 kg on the paper's arm, torques
bounded at the 0.6 ratio the paper states.

The shipped ``far_reach_payload`` hangs 1 kg on the hand: example-robot-data's Talos arm (shoulder
roll 22.3 N·m, wrist 6.6 N·m) cannot hold more at full reach. The paper's Talos (the reference's
``talos_stump.urdf``) has arm efforts 100/100/70/70/20/8/8 N·m and a 200 N·m torso; the Fig. 7 grid
file sets those (``scenarios/grids/fig7.yaml``, ``robot_config``), and this takes them from it. Rows:

- ``shipped``: the scenario as shipped (1 kg, the URDF's efforts, ratios 0.65 / 0.75);
- ``paper``: 9 kg (88.3 N on the gripper from 17 s), the paper's efforts, the retargeting's and the
  controller's torque ratio both 0.6.

Measured from 0.5 s (N, m): the fall; each sole's measured sagittal CoP (−τ_y / f_z, sole frame)
before the load (12–17 s), its peak after it and its mean over the last 2 s (both up to a fall:
a falling robot's soles say nothing; and only while the sole carries ≥ 100 N); the peak of
|τ measured| / effort per joint group after the load, the joint at it, and the time any joint spent
at ≥ 0.98 of its effort (the grid's ``saturated_s``), both until a fall.

    .venv/bin/python bench/bench_far_reach.py --docs docs/paper_results.md
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from doc_tables import run_cases  # noqa: E402

from seiko_teleop.server.grid.spec import load_grid  # noqa: E402
from seiko_teleop.server.grid.task import SATURATED, joint_groups, robot_for  # noqa: E402
from seiko_teleop.server.runner import ScenarioRunner  # noqa: E402
from seiko_teleop.server.scenario import load_scenario, parse_scenario  # noqa: E402

BEGIN, END = "<!-- bench:far_reach:begin -->", "<!-- bench:far_reach:end -->"
LOAD_AT = 17.0        # s, the scenario's load
ROWS = ("shipped", "paper")
MIN_NORMAL = 100.0    # N: a sole's CoP is counted only while it carries at least this


def case(name: str):
    """(scenario, robot) of a row."""
    scn = load_scenario("far_reach_payload")
    if name == "shipped":
        return scn, robot_for(scn.robot)
    data = scn.model_dump(mode="json", exclude_unset=True)
    load = next(e for e in data["events"] if "disturbance" in e)
    load["disturbance"]["force"] = [0.0, 0.0, round(-9.0 * 9.81, 3)]
    data["name"] = "far_reach_payload_9kg"
    config = {"joints": {"effort": load_grid("fig7").robot_config["joints"]["effort"]},
              "limits": {"torque_ratio": 0.6, "controller_torque_ratio": 0.6}}
    return parse_scenario(data), robot_for(scn.robot, json.dumps(config, sort_keys=True))


def run(name: str, _robot) -> dict:
    scn, robot = case(name)
    runner = ScenarioRunner(scn, robot=robot)
    effort, dt = robot.effort_limit, robot.dt
    peak, held = np.zeros(robot.n), np.zeros(robot.n)

    def on_tick(r):
        if r.time < LOAD_AT or r.plant.fell():
            return
        ratio = np.abs(r.plant.measurement.joint_torques) / effort
        np.maximum(peak, ratio, out=peak)
        held[ratio >= SATURATED] += dt

    m = runner.run(on_tick=on_tick)
    t = (np.arange(runner.tick) + 1) * dt
    t_end = m["fall_time_s"] if m["fell"] else t[-1]          # s: a falling robot's soles say nothing
    up = t <= t_end
    cop = {}
    for foot in ("left_foot", "right_foot"):
        w = runner.measured_log[: runner.tick, runner.pipeline.control.slices[foot]]
        x = np.where(w[:, 2] > MIN_NORMAL, -w[:, 4] / np.maximum(w[:, 2], 1.0), np.nan)   # m, sole frame
        cop[foot] = {"before": float(np.nanmean(x[(t >= 12.0) & (t < LOAD_AT)])),
                     "peak_after": float(np.nanmax(x[(t >= LOAD_AT) & up])),
                     "end": float(np.nanmean(x[(t >= t_end - 2.0) & up]))}
    groups = {}
    for g, ix in joint_groups(robot.joint_names).items():
        i = ix[int(np.argmax(peak[ix]))]
        groups[g] = {"ratio": round(float(peak[i]), 3), "joint": robot.joint_names[i]}
    return {"row": name, "fell": bool(m["fell"]), "fall_time_s": m["fall_time_s"], "cop_m": cop,
            "peak_torque_ratio": groups,
            "held_s": {robot.joint_names[i]: round(float(held[i]), 3) for i in np.flatnonzero(held)},
            "solver_failures": m["solver_failures"], "controller_faults": m["controller_faults"],
            "limits": [float(np.max(robot.torque_limit / robot.effort_limit)), robot.controller_torque_ratio]}


def _pair(cop: dict, key: str) -> str:
    return f"{cop['left_foot'][key]:.3f} / {cop['right_foot'][key]:.3f}"


def table(rows: list[dict], probe: dict) -> str:
    cols = ["row", "load (kg)", "torque ratio: retargeting / controller", "fell",
            "sagittal CoP, left / right sole (m): before the load", "peak after (until a fall)",
            "last 2 s (before a fall)",
            "peak τ / effort after the load: legs, torso, left arm (joint)", "joints held at their effort (s)"]
    lines = ["| " + " | ".join(cols) + " |", "|---" * len(cols) + "|"]
    for r in rows:
        c, g = r["cop_m"], r["peak_torque_ratio"]
        legs = max((g[k] for k in ("leg_left", "leg_right")), key=lambda x: x["ratio"])
        ratios = ", ".join(f"{x['ratio']:.2f} (`{x['joint'].removesuffix('_joint')}`)"
                           for x in (legs, g["torso"], g["arm_left"]))
        held = "; ".join(f"`{j.removesuffix('_joint')}` {s:.3f}" for j, s in r["held_s"].items()) or "none"
        fell = f"at {r['fall_time_s']:.1f} s" if r["fell"] else "no"
        kg = 1 if r["row"] == "shipped" else 9
        lines.append(f"| {r['row']} | {kg} | {r['limits'][0]:g} / {r['limits'][1]:g} | {fell} | "
                     f"{_pair(c, 'before')} | {_pair(c, 'peak_after')} | {_pair(c, 'end')} | {ratios} | {held} |")
    lines += ["", "Generated by `bench/bench_far_reach.py` (one lockstep run per row, ideal plant; stall probe chunk "
              f"median {probe['chunk_median_ms']:.2f} ms before the runs; the results do not depend on the machine)."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", nargs="+", default=list(ROWS), choices=ROWS)
    p.add_argument("--docs", type=Path, help="a docs page with the bench:far_reach markers")
    args = p.parse_args(argv)
    return run_cases([(r,) for r in args.rows], run, table, args.docs, BEGIN, END)


if __name__ == "__main__":
    raise SystemExit(main())
