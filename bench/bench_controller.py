"""Time one SEIKO Controller step (the flexible-state QP, eq. 11) in closed loop (--robot, default Talos); JSON.

Setup: the `seiko` pipeline on the MuJoCo robot standing in double support with the left hand
free, 3 s of warm-up, then ``--ticks`` ticks in which ``SeikoController.step`` is timed with
``time.perf_counter`` (the estimation and retargeting stages are timed too, for context). A second
case enables the left hand on a wall and pushes 30 N (three contacts). All times in ms.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_controller.py [--ticks 5000]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402
from machine import machine  # noqa: E402

from seiko_teleop.controller import load_robot  # noqa: E402
from seiko_teleop.server.runner import ScenarioRunner  # noqa: E402
from seiko_teleop.server.scenario import parse_scenario  # noqa: E402


def stats(a) -> dict:
    a = np.asarray(a) * 1e3
    return {"median": round(float(np.median(a)), 4), "p99": round(float(np.percentile(a, 99)), 4),
            "max": round(float(a.max()), 4)}


def case(robot, name: str, world: list, initial: dict, events: list, warmup: float, ticks: int) -> dict:
    duration = warmup + ticks * robot.dt
    scn = parse_scenario({"name": name, "duration": duration, "controller": "seiko", "world": world,
                          "initial": initial, "events": events})
    runner = ScenarioRunner(scn, robot=robot)
    ctrl = runner.pipeline.control.controller
    samples, original = [], ctrl.step

    def timed(*a, **k):
        t0 = time.perf_counter()
        out = original(*a, **k)
        if runner.time >= warmup:
            samples.append(time.perf_counter() - t0)
        return out

    ctrl.step = timed
    m = runner.run()
    k0 = int(round(warmup / robot.dt))
    return {"controller_step_ms": stats(samples),
            "retargeting_ms": stats(np.array(runner._timing[k0:]) / 1e3),
            "tick_ms": stats(np.array(runner._tick_ms[k0:]) / 1e3),
            "qp_iterations_last": ctrl.last_iterations, "fell": m["fell"], "controller_faults": m["controller_faults"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--ticks", type=int, default=5000)
    p.add_argument("--warmup", type=float, default=3.0)
    p.add_argument("--robot", default="talos", help="robot name or config path (default talos)")
    args = p.parse_args()
    robot = load_robot(args.robot)
    out = {"machine": machine(), "robot": robot.name}
    out["feet"] = case(robot, "feet", [], {"contacts": ["left_foot", "right_foot"]}, [], args.warmup, args.ticks)
    # a wall touching the left hand's contact sphere in the default posture (Talos: x = 0.427 m)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.q_default)
    hand = data.oMf[robot.frame_ids["left_hand"]].translation + [robot.effectors["left_hand"].contact_radius, 0, 0]
    wall = [{"type": "wall", "position": [float(x) for x in hand], "normal": [-1, 0, 0]}]
    out["feet_and_hand"] = case(robot, "feet_and_hand", wall,
                                {"contacts": ["left_foot", "right_foot", "left_hand"],
                                 "normals": {"left_hand": [-1, 0, 0]}},
                                [{"at": 0.5, "push": {"effector": "left_hand", "normal_force": 30.0}}],
                                args.warmup, args.ticks)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
