"""The hand-supported step-up at other step heights: the paper's limit case (issue 12).

The paper's Talos climbed a 15 cm step with a hand on a rail and fell at 20 cm, when the arm's
torque limits were exceeded in the contact switch (seiko-papers.md, the stairs video). This runs
the shipped ``step_up`` scenario with the step's height replaced (the box, and each foot's lift:
height + 5 cm, then 5 cm down onto the step; everything else as shipped) and reports, per height:
the fall, where the soles end (simulator ground truth), and how close each joint came to its
effort after the first 0.5 s: the peak of |τ measured| / effort over the run and over the weight
shift onto the step (the left foot's disable at 21.5 s until it leaves the floor, 32 s), the joint
with the least margin, the time each joint spent at ≥ 0.98 of its effort (the grid's
``saturated_s``) and when that first happened, and the SEIKO Controller's own bound
(``controller_torque_ratio`` × effort).

    .venv/bin/python bench/bench_step_height.py                   # 0.15 and 0.20 m
    .venv/bin/python bench/bench_step_height.py --heights 0.15 0.20 0.25 --docs docs/paper_results.md

Prints one JSON line per height and a Markdown table with the stall probe; ``--docs`` writes the
table between ``<!-- bench:step_height:begin -->`` and ``<!-- bench:step_height:end -->``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parent))
from doc_tables import run_cases  # noqa: E402

from seiko_teleop.server.grid.task import SATURATED  # noqa: E402  (|τ|/effort held at the effort, as the grid's)
from seiko_teleop.server.runner import ScenarioRunner  # noqa: E402
from seiko_teleop.server.scenario import load_scenario, parse_scenario  # noqa: E402

SHIFT = (21.5, 32.0)     # s, the left foot's unloading: the whole weight goes onto the step
SETTLE_S = 0.5           # s, the first half second (the robot settling on its soles) is not counted
BEGIN, END = "<!-- bench:step_height:begin -->", "<!-- bench:step_height:end -->"


def step_scenario(height: float):
    """``step_up`` with a ``height`` m step (shipped: 0.15)."""
    data = load_scenario("step_up").model_dump(mode="json", exclude_unset=True)
    step = data["world"][0]
    step["size"][2], step["position"][2] = height, height / 2
    lifts = [e for e in data["events"] if "move" in e and e["move"].get("delta", [0, 0, 0])[2] > 0]
    for e in lifts:
        e["move"]["delta"][2] = round(height + 0.05, 4)
    data["name"] = f"step_up_{round(height * 100)}cm"
    return parse_scenario(data)


def run(height: float, robot) -> dict:
    runner = ScenarioRunner(step_scenario(height), robot=robot, controller="seiko")
    effort = robot.effort_limit
    dt = robot.dt
    peak, peak_shift = np.zeros(robot.n), np.zeros(robot.n)
    data = robot.model.createData()
    soles = [robot.frame_ids[n] for n in ("left_foot", "right_foot")]

    held = np.zeros(robot.n)                  # s at ≥ SATURATED of the effort, per joint
    first: dict[int, float] = {}              # joint → first time (s) it reached SATURATED

    def on_tick(r):
        if r.time < SETTLE_S:
            return
        ratio = np.abs(r.plant.measurement.joint_torques) / effort
        np.maximum(peak, ratio, out=peak)
        at = ratio >= SATURATED
        held[at] += dt
        for i in np.flatnonzero(at):
            first.setdefault(int(i), r.time)
        if SHIFT[0] <= r.time < SHIFT[1]:
            np.maximum(peak_shift, ratio, out=peak_shift)

    m = runner.run(on_tick=on_tick)
    pin.framesForwardKinematics(robot.model, data, runner.plant.sim.q_pinocchio())
    end = [data.oMf[f].translation.round(3).tolist() for f in soles]
    worst = int(np.argmax(peak))
    arm = [i for i, j in enumerate(robot.joint_names) if j.startswith("arm_right")]
    worst_arm = arm[int(np.argmax(peak[arm]))]
    worst_shift = int(np.argmax(peak_shift))
    return {"height_m": height, "fell": bool(m["fell"]), "fall_time_s": m["fall_time_s"],
            "soles_end_m": end, "on_step": bool(all(abs(p[2] - height) < 0.02 for p in end)),
            "solver_failures": m["solver_failures"], "rejected_commands": len(m["rejected_commands"]),
            "peak_joint": robot.joint_names[worst], "peak_ratio": round(float(peak[worst]), 3),
            "peak_arm_joint": robot.joint_names[worst_arm], "peak_arm_ratio": round(float(peak[worst_arm]), 3),
            "shift_joint": robot.joint_names[worst_shift], "shift_ratio": round(float(peak_shift[worst_shift]), 3),
            "controller_bound_ratio": float(robot.controller_torque_ratio
                                            if np.isscalar(robot.controller_torque_ratio)
                                            else np.max(robot.controller_torque_ratio)),
            "held_s": {robot.joint_names[i]: round(float(held[i]), 3) for i in np.flatnonzero(held)},
            "first_held_s": {robot.joint_names[i]: round(t, 3) for i, t in sorted(first.items(), key=lambda x: x[1])},
            "ticks": runner.tick, "sim_time_s": round(runner.tick * dt, 3)}


def table(rows: list[dict], probe: dict) -> str:
    cols = ["step (m)", "fell", "soles end on the step", "solver failures", "refused commands",
            "peak τ / effort (joint)", "right arm's peak (joint)", "peak during the weight shift (joint)",
            "joints held at their effort: s in all (first at)"]
    lines = ["| " + " | ".join(cols) + " |", "|---" * len(cols) + "|"]
    for r in rows:
        fell = f"at {r['fall_time_s']:.1f} s" if r["fell"] else "no"
        lines.append(f"| {r['height_m']:.2f} | {fell} | {'yes' if r['on_step'] else 'no'} "
                     f"({r['soles_end_m'][0][2]:.3f}, {r['soles_end_m'][1][2]:.3f} m) | {r['solver_failures']} | "
                     f"{r['rejected_commands']} | {r['peak_ratio']:.2f} (`{r['peak_joint'].removesuffix('_joint')}`) | "
                     f"{r['peak_arm_ratio']:.2f} (`{r['peak_arm_joint'].removesuffix('_joint')}`) | "
                     f"{r['shift_ratio']:.2f} (`{r['shift_joint'].removesuffix('_joint')}`) | "
                     + ("; ".join(f"`{j.removesuffix('_joint')}` {r['held_s'][j]:.3f} s ({t:.1f} s)"
                                  for j, t in r["first_held_s"].items()) or "none") + " |")
    lines += ["", f"Generated by `bench/bench_step_height.py` (one lockstep run per height, the SEIKO Controller "
              f"bounding torques at {rows[0]['controller_bound_ratio']:g} × effort; stall probe chunk median "
              f"{probe['chunk_median_ms']:.2f} ms before the runs; the results do not depend on the machine)."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--heights", type=float, nargs="+", default=[0.15, 0.20])
    p.add_argument("--docs", type=Path, help="a docs page with the bench:step_height markers")
    args = p.parse_args(argv)
    return run_cases([(h,) for h in args.heights], run, table, args.docs, BEGIN, END)


if __name__ == "__main__":
    raise SystemExit(main())
