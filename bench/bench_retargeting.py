"""Time one ``Retargeter.step()`` (Talos: 32 joints, nv 38; ``--robot g1``: 29, nv 35) and print JSON.

Setup: reset to the default posture (both feet enabled), enable the left hand as a point contact on a
wall (normal −x), step through the startup ramp (``--warmup`` s, default 2.5), then time ``--ticks``
ticks with ``time.perf_counter`` around ``step()``. Two cases:

- ``static``: nothing commanded, the right hand free and idle;
- ``moving``: the right hand goes back and forth over 0.2 m along x at 0.05 m/s (a new ``move`` is
  issued each time the previous goal is reached, so it is moving throughout).

Each case runs twice: plain (for ``step_ms``) and with the equilibrium update, ``RetargetingQP.build``
and ``RetargetingQP.solve`` wrapped in timers (for the breakdown, ~0.1 µs of overhead per wrapper).
ProxSuite's own ``run_time`` (µs, ``compute_timings``) and iteration counts are reported too.
All times are in ms. Reproduce with ``make bench`` or
``OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_retargeting.py``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # BLAS threads on these tiny matrices cost ~40 %
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from machine import cpu_model  # noqa: E402

from seiko_teleop.controller import Retargeter, load_robot  # noqa: E402


def stats(samples_s: list[float]) -> dict[str, float]:
    """Median, 99th percentile, max and mean of durations given in seconds, as ms."""
    a = np.asarray(samples_s) * 1e3
    return {"median": round(float(np.median(a)), 4), "p99": round(float(np.percentile(a, 99)), 4),
            "max": round(float(a.max()), 4), "mean": round(float(a.mean()), 4)}


class Timed:
    """Wraps a bound method and records the wall time of every call (s)."""

    def __init__(self, fn):
        self.fn, self.samples = fn, []

    def __call__(self, *args, **kwargs):
        t0 = time.perf_counter()
        out = self.fn(*args, **kwargs)
        self.samples.append(time.perf_counter() - t0)
        return out


def make_retargeter(robot) -> Retargeter:
    rt = Retargeter(robot)
    rt.set_contact("left_hand", True, normal=[-1.0, 0.0, 0.0])
    return rt


def drive(rt: Retargeter, case: str, direction: list[float]) -> None:
    """Keep the right hand moving in the ``moving`` case: reverse the goal once it is reached."""
    if case != "moving":
        return
    f = rt.filters["right_hand"]
    if f.goal is None or np.linalg.norm(f.goal.position - f.ref_p) < 1e-4:
        direction[0] = -direction[0]
        rt.move("right_hand", delta=[0.2 * direction[0], 0.0, 0.0], speed=0.05)


def run_case(robot, case: str, ticks: int, warmup: float, breakdown: bool) -> dict:
    rt = make_retargeter(robot)
    direction = [-1.0]
    for _ in range(int(round(warmup / rt.dt))):
        drive(rt, case, direction)
        rt.step()
    timers = {}
    if breakdown:
        rt.qp.qp.settings.compute_timings = True
        timers = {"equilibrium_update": Timed(rt.qp.eq.update), "qp_build": Timed(rt.qp.build),
                  "qp_solve": Timed(rt.qp.solve)}
        rt.qp.eq.update, rt.qp.build, rt.qp.solve = (timers["equilibrium_update"], timers["qp_build"],
                                                     timers["qp_solve"])
    step_s, iters, prox_us, failures = [], [], [], 0
    for _ in range(ticks):
        drive(rt, case, direction)
        t0 = time.perf_counter()
        report = rt.step()
        step_s.append(time.perf_counter() - t0)
        failures += not report.ok
        iters.append(report.iterations)
        if breakdown:
            prox_us.append(rt.qp.qp.results.info.run_time)
    out = {"step_ms": stats(step_s), "failures": failures,
           "iterations": {"mean": round(float(np.mean(iters)), 2), "max": int(np.max(iters))}}
    if breakdown:
        out["breakdown_ms"] = {name: stats(t.samples) for name, t in timers.items()}
        out["breakdown_ms"]["proxsuite_run_time"] = stats(list(np.asarray(prox_us) * 1e-6))
        medians = sum(v["median"] for k, v in out["breakdown_ms"].items() if k != "proxsuite_run_time")
        out["breakdown_ms"]["rest_median"] = round(out["step_ms"]["median"] - medians, 4)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=5000, help="timed ticks per case (default 5000)")
    parser.add_argument("--warmup", type=float, default=2.5, help="seconds stepped before timing (default 2.5)")
    parser.add_argument("--cases", nargs="+", default=["static", "moving"], choices=["static", "moving"])
    parser.add_argument("--robot", default="talos", help="robot name or config path (default talos)")
    args = parser.parse_args()
    robot = load_robot(args.robot)
    result = {"robot": robot.name, "joints": robot.n, "nv": robot.nv, "ticks": args.ticks,
              "warmup_s": args.warmup, "cpu": cpu_model(), "cores": os.cpu_count(),
              "python": platform.python_version(), "load_average_1min_before": round(os.getloadavg()[0], 2),
              "cases": {}}
    for case in args.cases:
        plain = run_case(robot, case, args.ticks, args.warmup, breakdown=False)
        timed = run_case(robot, case, args.ticks, args.warmup, breakdown=True)
        plain["breakdown_ms"] = timed["breakdown_ms"]
        plain["step_ms_instrumented"] = timed["step_ms"]
        result["cases"][case] = plain
    result["load_average_1min_after"] = round(os.getloadavg()[0], 2)   # other processes inflate p99/max
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
