"""Time the MuJoCo simulation of Talos standing and print the figures as JSON.

Setup: ``Simulation(load_robot())`` (primitive sole boxes and hand spheres, link collision meshes
against the floor only, 32 position servos, implicitfast, 1 ms), reset to the default posture,
``--warmup`` s (default 2) of standing, then:

- ``mj_step``: ``--steps`` (default 20000) bare ``mujoco.mj_step`` calls, each timed with
  ``time.perf_counter`` (µs: median, p99, max, mean);
- ``control_period``: ``--periods`` (default 10000) ``Simulation.step()`` calls (one 2 ms control
  period = 2 physics steps, with command interpolation and fall checks) each followed by
  ``read_sensors()``, as the control loop uses it (µs per period);
- real-time factor = simulated time / wall time, for both loops (the bare one, and the whole
  ``step()`` + ``read_sensors()`` loop).

Reproduce with ``OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_sim.py``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from machine import cpu_model  # noqa: E402

from seiko_teleop.controller.robot import load_robot  # noqa: E402
from seiko_teleop.sim import Simulation  # noqa: E402


def stats_us(samples_s) -> dict[str, float]:
    a = np.asarray(samples_s) * 1e6
    return {"median": round(float(np.median(a)), 2), "p99": round(float(np.percentile(a, 99)), 2),
            "max": round(float(a.max()), 2), "mean": round(float(a.mean()), 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--periods", type=int, default=10000)
    ap.add_argument("--warmup", type=float, default=2.0)
    args = ap.parse_args()

    robot = load_robot()
    t0 = time.perf_counter()
    sim = Simulation(robot)
    build_s = time.perf_counter() - t0
    sim.step(args.warmup)
    m, d = sim.model, sim.data

    samples = np.empty(args.steps)
    wall0 = time.perf_counter()
    for i in range(args.steps):
        t = time.perf_counter()
        mujoco.mj_step(m, d)
        samples[i] = time.perf_counter() - t
    bare_wall = time.perf_counter() - wall0
    bare = stats_us(samples)

    sim.reset(robot.q_default)
    sim.step(args.warmup)
    periods = np.empty(args.periods)
    wall0 = time.perf_counter()
    for i in range(args.periods):
        t = time.perf_counter()
        sim.step()
        sim.read_sensors()
        periods[i] = time.perf_counter() - t
    loop_wall = time.perf_counter() - wall0
    gt = sim.ground_truth()

    out = {
        "machine": {"cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
                    "mujoco": mujoco.__version__},
        "model": {"nq": m.nq, "nv": m.nv, "nbody": m.nbody, "ngeom": m.ngeom, "nmesh": m.nmesh,
                  "nu": m.nu, "timestep_s": m.opt.timestep, "control_dt_s": sim.control_dt,
                  "build_ms": round(build_s * 1e3, 1), "contacts_standing": int(d.ncon)},
        "mj_step_us": bare,
        "mj_step_rtf": round(args.steps * m.opt.timestep / bare_wall, 1),
        "control_period_us": stats_us(periods),
        "control_loop_rtf": round(args.periods * sim.control_dt / loop_wall, 1),
        "steps": args.steps, "periods": args.periods,
        "still_standing": not gt.fell,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
