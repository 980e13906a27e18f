"""The SEIKO Controller's wrench gain Kp (eq. 10, ``gain_p`` 1/s) compared on the paper's force
scenarios: the reference code's 0.2 against ours, on the ideal and the realistic plant (issue 12).

    .venv/bin/python bench/bench_gain_p.py                       # 3 scenarios × 2 gains × 2 plants
    .venv/bin/python bench/bench_gain_p.py --docs docs/paper_results.md

Each run is a whole lockstep run of the scenario in its own mode sequence with
``controller_gains.gain_p`` replaced (the rest of the scenario, Kd included, unchanged). Measured
(N, s), from the runner's logs of desired and measured wrenches in the contact frames:

- ``inconsistent_reference`` (Fig. S1; the controller starts at 6 s): the error of the split
  (left − right sole normal force, measured − desired) when the controller starts, the settling
  time after 6 s to within 20 N of the desired split for good, the overshoot past it, and its mean
  error over the last 2 s;
- ``hand_support_disturbance`` (Fig. S2; 200 N on the torso from 16 s): the right hand's normal
  force, its largest error after the push, its mean error 10–18 s after it, and the settling time
  to within 2 N for good;
- ``wall_push`` (Fig. 3): the left hand's normal force, mean error on the 75 N plateau (24–28 s)
  and the largest error over the pushing (9–37 s).

Prints one JSON line per run and a Markdown table (with the machine's stall probe); ``--docs``
writes the table between ``<!-- bench:gain_p:begin -->`` and ``<!-- bench:gain_p:end -->``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]
from doc_tables import run_cases  # noqa: E402
from paper_figures import on_plant  # noqa: E402

from seiko_teleop.server.runner import ScenarioRunner  # noqa: E402
from seiko_teleop.server.scenario import load_scenario  # noqa: E402
from tests.paper_runs import series  # noqa: E402  (one wrench component over a run, as the paper tests read it)

SCENARIOS = ("inconsistent_reference", "hand_support_disturbance", "wall_push")
BEGIN, END = "<!-- bench:gain_p:begin -->", "<!-- bench:gain_p:end -->"
SPLIT_BAND = 20.0        # N, S1's settled band on the split error (≈ 5 % of the 416 N per sole)


def settle_time(t: np.ndarray, err: np.ndarray, band: float, t0: float) -> float | None:
    """s after ``t0`` from which ``|err| < band`` holds to the end (None if it never does)."""
    outside = np.nonzero((np.abs(err) >= band) & (t >= t0))[0]
    if len(outside) == 0:
        return 0.0
    last = outside[-1]
    return None if last == len(t) - 1 else float(t[last + 1] - t0)


def measure(name: str, runner: ScenarioRunner) -> dict:
    t = (np.arange(runner.tick) + 1) * runner.robot.dt
    m = runner.metrics_at_end
    out = {"fell": bool(m["fell"]), "fall_time_s": m.get("fall_time_s")}
    if name == "inconsistent_reference":
        # the split: left − right normal force, measured against desired (a mass error moves both
        # soles' forces together, which the split does not see: the test's "equal split")
        split = series(runner, "left_foot", 2, "measured") - series(runner, "right_foot", 2, "measured")
        e = split - (series(runner, "left_foot", 2, "desired") - series(runner, "right_foot", 2, "desired"))
        k6 = int(round(6.0 / runner.robot.dt))
        sign = np.sign(e[k6])
        last = t >= t[-1] - 2.0
        out.update(split_error_6s_n=float(abs(e[k6])), settle_s=settle_time(t, e, SPLIT_BAND, 6.0),
                   overshoot_n=float(max(0.0, np.max(-sign * e[k6:]))),
                   final_error_n=float(np.mean(np.abs(e[last]))))
    elif name == "hand_support_disturbance":
        e = series(runner, "right_hand", 2, "measured") - series(runner, "right_hand", 2, "desired")
        after = t >= 16.0
        out.update(peak_error_n=float(np.max(np.abs(e[after]))),
                   error_26_34_n=float(np.mean(np.abs(e[(t >= 26.0) & (t < 34.0)]))),
                   settle_s=settle_time(t, e, 2.0, 16.0))
    elif name == "wall_push":
        e = series(runner, "left_hand", 2, "measured") - series(runner, "left_hand", 2, "desired")
        out.update(error_75_n=float(np.mean(np.abs(e[(t >= 24.0) & (t < 28.0)]))),
                   peak_error_n=float(np.max(np.abs(e[(t >= 9.0) & (t < 37.0)]))))
    return out


def run(name: str, gain_p: float, plant: str, robot) -> dict:
    scn = on_plant(load_scenario(name), plant)
    gains = scn.controller_gains.model_copy(update={"gain_p": gain_p})
    runner = ScenarioRunner(scn.model_copy(update={"controller_gains": gains}), robot=robot)
    wall = time.perf_counter()
    runner.metrics_at_end = runner.run()
    return {"scenario": name, "gain_p": gain_p, "plant": plant, **measure(name, runner),
            "wall_s": round(time.perf_counter() - wall, 1)}


def fmt(x, unit: str = "") -> str:
    return "–" if x is None else f"{x:.1f}{unit}"


def table(rows: list[dict], probe: dict) -> str:
    columns = ["plant", "Kp (1/s)", "S1: split settles to 20 N (s)", "S1: split overshoot (N)",
               "S1: split error, last 2 s (N)", "S2: peak error after the push (N)", "S2: error 10–18 s after (N)",
               "S2: settles to 2 N (s)", "wall push: error at 75 N (N)", "wall push: peak error (N)", "falls"]
    lines = ["| " + " | ".join(columns) + " |", "|---" * len(columns) + "|"]
    key = {(r["scenario"], r["gain_p"], r["plant"]): r for r in rows}
    for plant in dict.fromkeys(r["plant"] for r in rows):
        for gp in dict.fromkeys(r["gain_p"] for r in rows):
            s1, s2, w = (key.get((s, gp, plant), {}) for s in SCENARIOS)
            falls = [f"{s} at {r['fall_time_s']:.1f} s" for s, r in zip(SCENARIOS, (s1, s2, w)) if r.get("fell")]
            lines.append(f"| {plant} | {gp:g} | {fmt(s1.get('settle_s'))} | {fmt(s1.get('overshoot_n'))} | "
                         f"{fmt(s1.get('final_error_n'))} | {fmt(s2.get('peak_error_n'))} | "
                         f"{fmt(s2.get('error_26_34_n'))} | {fmt(s2.get('settle_s'))} | {fmt(w.get('error_75_n'))} | "
                         f"{fmt(w.get('peak_error_n'))} | {', '.join(falls) or 'none'} |")
    lines.append("")
    lines.append(f"Generated by `bench/bench_gain_p.py` (one lockstep run per cell; stall probe chunk median "
                 f"{probe['chunk_median_ms']:.2f} ms before the runs; the results do not depend on the machine).")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gains", type=float, nargs="+", default=[0.2, 0.6])
    p.add_argument("--plants", nargs="+", default=["ideal", "realistic"])
    p.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS)
    p.add_argument("--docs", type=Path, help="a docs page with the bench:gain_p markers")
    args = p.parse_args(argv)
    cases = [(name, gp, plant) for plant in args.plants for gp in args.gains for name in args.scenarios]
    return run_cases(cases, run, table, args.docs, BEGIN, END)


if __name__ == "__main__":
    raise SystemExit(main())
