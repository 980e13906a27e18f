"""Whole-body damping versus Kd (paper Fig. 5): logarithmic decrement of the pelvis sway; JSON out.

Runs the shipped ``torso_pushes`` scenario (SEIKO Controller, 60 N × 0.15 s forward pushes on the
torso every 4 s; ``--pushes N`` repeats them N times, the scenario has 3) once per Kd, records the
IMU's sagittal angular velocity (gyro y, rad/s, base frame) and, after each push, the successive
peaks of |ω| (half a period apart). Two decrements:

- ``log_decrement``: the mean of log(|ω_k| / |ω_k+1|) over the first ``--peaks`` peaks after each
  push, **per half period** (kept: tests/test_paper_torso_pushes.py reads it);
- ``period_decrement``: the paper's δ = log(ω(t)/ω(t+T)) with T the **period** (same-sign peaks,
  |ω_k| / |ω_k+2|), averaged over the first ``--peaks`` − 1 pairs after each push; its median over
  the pushes and the 20–80 % band (Fig. 5 shows the median and that band over 10–12 pushes).

``--plant ideal|realistic`` picks the robot config's plant preset (``model_error.preset``);
``--model-error JSON`` adds model-error keys on top (e.g. '{"servo_damping_time": 0.01}').

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_damping.py [--kd 0 0.01 0.02 0.05] [--plot PNG]
        [--plant realistic] [--pushes 10]

``--plot docs/figures/torso_pushes.png`` also draws the sagittal angular velocity per Kd (Fig. 5's
quantity), the figure of docs/paper_results.md.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402

import numpy as np  # noqa: E402

from seiko_teleop.controller import load_robot  # noqa: E402
from seiko_teleop.server.runner import ScenarioRunner  # noqa: E402
from seiko_teleop.server.scenario import load_scenario  # noqa: E402


def peaks(signal: np.ndarray, min_spacing: int) -> np.ndarray:
    """Indices of the local maxima of |signal| at least ``min_spacing`` samples apart."""
    a = np.abs(signal)
    idx = [i for i in range(1, len(a) - 1) if a[i] >= a[i - 1] and a[i] > a[i + 1]]
    out: list[int] = []
    for i in idx:
        if out and i - out[-1] < min_spacing:
            if a[i] > a[out[-1]]:
                out[-1] = i
            continue
        out.append(i)
    return np.array(out, dtype=int)


def decrement(gyro: np.ndarray, dt: float, pushes: list[float], n_peaks: int) -> dict:
    t = (np.arange(len(gyro)) + 1) * dt
    values, first_peaks, spacings = [], [], []
    for t0 in pushes:
        seg_mask = (t > t0 + 0.15) & (t < t0 + 3.5)
        seg = gyro[seg_mask]
        p = peaks(seg, int(0.15 / dt))[:n_peaks + 1]
        amps = np.abs(seg[p])
        if len(amps) >= 2:
            values += list(np.log(amps[:-1] / amps[1:]))
            first_peaks.append(float(amps[0]))
            spacings += list(np.diff(p) * dt)
    return {"log_decrement": round(float(np.mean(values)), 3) if values else None,
            "first_peak_rad_s": round(float(np.mean(first_peaks)), 4) if first_peaks else None,
            "peak_spacing_s": round(float(np.mean(spacings)), 3) if spacings else None}


def period_decrement(gyro: np.ndarray, dt: float, pushes: list[float], n_peaks: int) -> dict:
    """Per push: mean of log(|ω_k| / |ω_k+2|) (one period apart) over the first peaks after it;
    the median over pushes, the 20–80 % band, and the mean peak spacing (half period, s)."""
    t = (np.arange(len(gyro)) + 1) * dt
    per_push, spacings, first = [], [], []
    for t0 in pushes:
        seg = gyro[(t > t0 + 0.15) & (t < t0 + 3.5)]
        p = peaks(seg, int(0.15 / dt))[:n_peaks + 1]
        a = np.abs(seg[p])
        if len(a) >= 3:
            per_push.append(float(np.mean(np.log(a[:-2] / a[2:]))))
            spacings += list(np.diff(p) * dt)
            first.append(float(a[0]))
    if not per_push:
        return {"period_decrement": None}
    v = np.array(per_push)
    return {"period_decrement": round(float(np.median(v)), 3),
            "period_decrement_band": [round(float(np.percentile(v, 20)), 3), round(float(np.percentile(v, 80)), 3)],
            "pushes_measured": len(v), "period_s": round(2.0 * float(np.mean(spacings)), 3),
            "first_peak_median_rad_s": round(float(np.median(first)), 4)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--kd", type=float, nargs="+", default=[0.0, 0.01, 0.02, 0.05])
    p.add_argument("--peaks", type=int, default=3)
    p.add_argument("--plot", help="write a PNG of the pelvis sagittal angular velocity per Kd")
    p.add_argument("--plant", help="plant preset of the robot config (ideal, realistic)")
    p.add_argument("--model-error", default="{}", help="JSON model-error keys added on top of the preset")
    p.add_argument("--pushes", type=int, help="number of pushes, every 4 s from 3 s (default: the scenario's)")
    args = p.parse_args()
    robot = load_robot()
    base = load_scenario("torso_pushes")
    extra = json.loads(args.model_error)
    if args.plant is not None:
        extra["preset"] = args.plant
    if extra:
        from seiko_teleop.sim import ModelError
        merged = {**(base.model_error.model_dump(exclude_unset=True) if base.model_error else {}), **extra}
        base = base.model_copy(update={"model_error": ModelError.model_validate(merged)})
    if args.pushes is not None:
        push = next(e for e in base.events if e.kind == "disturbance")
        events = [push.model_copy(update={"at": 3.0 + 4.0 * k}) for k in range(args.pushes)]
        base = base.model_copy(update={"events": events, "duration": 3.0 + 4.0 * args.pushes})
    pushes = [e.at for e in base.events if e.kind == "disturbance"]
    from machine import machine  # bench/ is on sys.path when run as a script

    out = {"machine": machine(), "plant": extra or {"preset": "(robot default)"}, "runs": {}}
    traces: dict[float, np.ndarray] = {}
    for kd in args.kd:
        scn = base.model_copy(update={"controller_gains": base.controller_gains.model_copy(update={"gain_d": kd})})
        gyro: list[float] = []
        runner = ScenarioRunner(scn, robot=robot)
        m = runner.run(on_tick=lambda r, g=gyro: g.append(float(r.plant.measurement.imu_angular_velocity[1])))
        traces[kd] = np.array(gyro)
        out["runs"][str(kd)] = {"fell": m["fell"], **decrement(traces[kd], robot.dt, pushes, args.peaks),
                                **period_decrement(traces[kd], robot.dt, pushes, args.peaks)}
    d = {kd: r.get("period_decrement") for kd, r in out["runs"].items()}
    if "0.0" in d and "0.05" in d and d["0.0"]:
        out["ratio_kd_0.05_over_0"] = round(d["0.05"] / d["0.0"], 2)
    print(json.dumps(out, indent=1))
    if args.plot:
        plot(traces, robot.dt, pushes, out["runs"], args.plot)


def plot(traces: dict[float, np.ndarray], dt: float, pushes: list[float], runs: dict, path: str) -> None:
    """One panel: the IMU's sagittal angular velocity (rad/s) per Kd, pushes marked."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 3.2))
    for kd, gyro in traces.items():
        t = (np.arange(len(gyro)) + 1) * dt
        ax.plot(t, gyro, lw=1.0, label=f"Kd = {kd:g}  (log decrement {runs[str(kd)]['log_decrement']})")
    for t0 in pushes:
        ax.axvspan(t0, t0 + 0.15, color="0.85")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("pelvis ω_y (rad/s)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("torso_pushes\nFig. 5: short torso pushes; the log decrement grows with Kd "
                 "(hardware 0.19 / 0.29 / 0.57 for Kd 0 / 0.01 / 0.05)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
