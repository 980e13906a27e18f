"""SEIKO in your own loop: retargeting + SEIKO Controller driving the MuJoCo Talos, no bus, no server.

    python examples/own_loop.py                # 3 s: the left hand goes 5 cm forward and 5 cm up
    python examples/own_loop.py --seconds 5 --dx 0.08

Every ``robot.dt`` (2 ms): read the simulated sensors, ``ControlPipeline.tick`` (estimation →
retargeting → controller), send the joint position commands to the simulated servos. The hand
target is put on a straight line from its start to the goal, one pose per tick, with
``Retargeter.set_target`` (your own trajectory; ``Retargeter.move`` would use the eq.-8 filter).
A real robot driver takes the simulation's place: it needs only ``read_sensors`` (the fields of
``controller.Measurements``) and ``set_joint_commands``.

Prints the hand's retargeted and simulated positions and the feet's measured vertical forces, and
returns them from :func:`run` (m, N).
"""

from __future__ import annotations

import argparse

import numpy as np
import pinocchio as pin

from seiko_teleop.controller import ControlPipeline, load_robot, place_on_floor
from seiko_teleop.sim import Simulation


def run(seconds: float = 3.0, dx: float = 0.05, dz: float = 0.05, hand: str = "left_hand") -> dict:
    """Run ``seconds`` of simulated time; returns the goal, the hand's final retargeted (``desired``)
    and simulated (``measured``) world positions (m) and the feet's final measured normal forces (N)."""
    robot = load_robot()
    feet = ["left_foot", "right_foot"]
    q0 = place_on_floor(robot.model, robot.q_default, [robot.frame_ids[f] for f in feet])
    sim = Simulation(robot)
    sim.reset(q0)
    pipeline = ControlPipeline(robot, "seiko")
    pipeline.reset(q0, feet)
    rt = pipeline.retargeter
    start = rt.effector_pose(hand)
    p0, R0 = start.translation.copy(), start.rotation.copy()
    goal = p0 + np.array([dx, 0.0, dz])
    ramp = max(1, int(round(0.6 * seconds / robot.dt)))          # straight line over 60 % of the run
    ticks = int(round(seconds / robot.dt))
    for k in range(ticks):
        s = min(1.0, (k + 1) / ramp)
        rt.set_target(hand, pin.SE3(R0, p0 + s * (goal - p0)))
        theta, report = pipeline.tick(sim.read_sensors())
        if not report.controller_ok:
            print(f"t = {k * robot.dt:.3f} s: controller {report.controller_status}: {report.controller_error}")
        sim.set_joint_commands(theta)
        sim.step()
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, sim.q_pinocchio())
    reading = sim.read_sensors()
    return {"goal": goal, "desired": rt.effector_pose(hand).translation.copy(),
            "measured": data.oMf[robot.frame_ids[hand]].translation.copy(),
            "feet_fz": {f: float(reading.wrenches[f][2]) for f in feet}, "fell": sim.ground_truth().fell,
            "controller_faults": pipeline.controller_faults}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--dx", type=float, default=0.05, help="m, forward (world x)")
    ap.add_argument("--dz", type=float, default=0.05, help="m, up (world z)")
    args = ap.parse_args(argv)
    out = run(args.seconds, args.dx, args.dz)
    np.set_printoptions(precision=4, suppress=True)
    print(f"goal      {out['goal']} m")
    print(f"desired   {out['desired']} m (retargeted)")
    print(f"measured  {out['measured']} m (simulated robot)")
    print("feet fz   " + ", ".join(f"{f} {v:.1f} N" for f, v in out["feet_fz"].items()))
    print(f"fell      {out['fell']}, controller faults {out['controller_faults']}")
    return 1 if out["fell"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
