"""One grid run, as executed by a Dask worker: build the run's scenario, simulate it, measure.

:func:`run_task` is the function the engine submits (one task per run). It loads the robot once per
worker process, checks the worker runs the same code as the client (``code_version``), runs the
scenario with :class:`server.runner.ScenarioRunner` (``stop_at_fall``: the run ends at a fall) and
returns a JSON-serialisable record. Any exception propagates: the engine reports it as an error.

Per-run metrics (from the simulator's ground truth and sensors, sampled every tick after
``settle_skip`` s so the reset transient of the servos is not counted):

- ``fell``, ``fall_time_s``, ``fall_reason``, ``min_base_height_m``;
- ``peak_torque_ratio``: per joint group (legs, torso, each arm) max |τ_measured| / effort, with the
  joint; ``saturated_s``: per joint whose ratio reached ``SATURATED`` the time spent there (s);
- ``hand_speed_peak_mps``: the effector's true speed, max over 0.1 s windows; the commanded speed
  beside it (``speed`` axis) shows where the joint-rate bounds cap the motion;
- ``hand_tracking_error_m``: true effector position vs the retargeted one, RMS and max;
- ``reach_m``: farthest distance of the true effector from its start; ``foot_slip_m``: max
  horizontal displacement of each foot's sole site from its start;
- ``solver_failures``, ``controller_faults``, ``rejected_commands``, force-tracking RMS per foot;
- ``wall_time_s``, ``sim_time_s``, ``realtime_factor``, the worker's host and pid.
"""

from __future__ import annotations

import os
import socket
from functools import lru_cache

import numpy as np

from seiko_teleop.server.grid.generator import Run, build_scenario
from seiko_teleop.server.grid.results import code_version
from seiko_teleop.server.grid.spec import Grid

SATURATED = 0.98          # |τ|/effort from which a joint counts as saturated
SPEED_WINDOW_S = 0.1      # s, window of the hand speed


@lru_cache(maxsize=4)
def robot_for(name: str, config_json: str = "{}"):
    """Robot ``name`` (shipped name or TOML path) with the tables of ``config_json`` (a grid's
    ``robot_config``) merged into its config, one level below the top: ``{"joints": {"effort": ...}}``
    replaces ``[joints.effort]`` and keeps the other ``[joints]`` tables. Loaded once per process."""
    import json
    import tomllib

    from seiko_teleop.controller.robot import config_path, robot_from_config

    with open(config_path(name), "rb") as f:
        cfg = tomllib.load(f)
    for table, entries in json.loads(config_json).items():
        cfg[table] = {**cfg.get(table, {}), **entries} if isinstance(entries, dict) else entries
    return robot_from_config(cfg)


def joint_groups(joint_names: list[str]) -> dict[str, np.ndarray]:
    """Joint indices per group: ``leg_left`` ... from the names' first two words (``torso``, ``head``
    and ``gripper`` joints by their first word)."""
    groups: dict[str, list[int]] = {}
    for i, j in enumerate(joint_names):
        words = j.split("_")
        g = "_".join(words[:2]) if words[0] in ("leg", "arm") else words[0]
        groups.setdefault(g, []).append(i)
    return {g: np.array(ix) for g, ix in groups.items()}


class RunProbe:
    """Per-tick measurements of one run (``on_tick`` of the runner); preallocated, O(1) per tick."""

    def __init__(self, runner, effector: str, settle_skip: float = 0.5):
        self.runner = runner
        robot = runner.robot
        self.effort = robot.effort_limit
        self.effector = effector
        sim = runner.plant.sim
        self.data = sim.data
        self.site = {n: sim.model.site(e.site).id for n, e in sim.sim_model.effectors.items()}
        self.skip_ticks = int(round(settle_skip / robot.dt))
        n = int(round(runner.scenario.duration / robot.dt)) + 1
        self.hand = np.zeros((n, 3))
        self.hand_desired = np.zeros((n, 3))
        self.peak_ratio = np.zeros(robot.n)
        self.saturated_ticks = np.zeros(robot.n, dtype=int)
        self.feet = [n for n, e in robot.effectors.items() if e.kind == "plane"]
        self.feet0 = {f: self.data.site_xpos[self.site[f], :2].copy() for f in self.feet}
        self.slip = dict.fromkeys(self.feet, 0.0)
        self.k = 0

    def __call__(self, runner) -> None:
        k = self.k
        self.hand[k] = self.data.site_xpos[self.site[self.effector]]
        self.hand_desired[k] = runner.retargeter.effector_pose(self.effector).translation
        if k >= self.skip_ticks:
            ratio = np.abs(runner.plant.measurement.joint_torques) / self.effort
            np.maximum(self.peak_ratio, ratio, out=self.peak_ratio)
            self.saturated_ticks += ratio >= SATURATED
            if k % 10 == 0:
                for f in self.feet:
                    d = float(np.linalg.norm(self.data.site_xpos[self.site[f], :2] - self.feet0[f]))
                    self.slip[f] = max(self.slip[f], d)
        self.k = k + 1

    def metrics(self) -> dict:
        robot, k, dt = self.runner.robot, self.k, self.runner.robot.dt
        hand, desired = self.hand[:k], self.hand_desired[:k]
        w = max(1, int(round(SPEED_WINDOW_S / dt)))
        speed = np.linalg.norm(hand[w:] - hand[:-w], axis=1) / (w * dt) if k > w else np.zeros(1)
        err = np.linalg.norm(hand[self.skip_ticks:] - desired[self.skip_ticks:], axis=1) if k > self.skip_ticks \
            else np.zeros(1)
        groups = {}
        for g, ix in joint_groups(robot.joint_names).items():
            i = ix[int(np.argmax(self.peak_ratio[ix]))]
            groups[g] = {"ratio": round(float(self.peak_ratio[i]), 4), "joint": robot.joint_names[i]}
        sat = {robot.joint_names[i]: round(float(self.saturated_ticks[i] * dt), 3)
               for i in np.flatnonzero(self.saturated_ticks)}
        return {
            "hand_speed_peak_mps": round(float(speed.max()), 4),
            "hand_tracking_error_m": {"rms": round(float(np.sqrt(np.mean(err ** 2))), 4),
                                      "max": round(float(err.max()), 4)},
            "reach_m": round(float(np.linalg.norm(hand - hand[0], axis=1).max()) if k else 0.0, 4),
            "peak_torque_ratio": groups,
            "saturated_s": sat,
            "foot_slip_m": {f: round(v, 4) for f, v in self.slip.items()},
        }


def run_task(grid_data: dict, run: dict, expected_version: str, key: str) -> dict:
    """Run one grid run on this worker; returns its record (the key's fields plus the metrics)."""
    from seiko_teleop.server.grid.spec import Grid
    from seiko_teleop.server.runner import ScenarioRunner

    try:
        from distributed import get_worker
        get_worker().log_event("seiko-grid", {"key": key, "event": "start", "pid": os.getpid()})
    except ValueError:                     # not on a Dask worker (direct call): nothing to log
        pass
    version = code_version()
    if version != expected_version:
        raise RuntimeError(f"worker {socket.gethostname()} runs code version {version}, the client "
                           f"{expected_version}: install the same seiko-teleop on every worker")
    grid = Grid.model_validate(grid_data)
    r = Run(**run)
    robot = grid.load_robot()
    scenario = build_scenario(grid, r, robot)
    runner = ScenarioRunner(scenario, robot=robot)
    probe = RunProbe(runner, grid.sequence.effector)
    m = runner.run(on_tick=probe)
    truth = runner.plant.sim.ground_truth()
    out = {
        "status": "fell" if m["fell"] else "ok",
        "fell": bool(m["fell"]),
        "fall_time_s": m["fall_time_s"],
        "fall_reason": truth.fall_reason,
        "min_base_height_m": round(float(m["min_base_height_m"]), 4),
        "duration_s": scenario.duration,
        "sim_time_s": round(m["sim_time_s"], 4),
        "wall_time_s": round(m["wall_time_s"], 3),
        "realtime_factor": round(m["realtime_factor"], 4),
        "tick_ms": {k: round(v, 4) for k, v in m["timing_ms"]["tick"].items()},
        "solver_failures": m["solver_failures"],
        "controller_faults": m["controller_faults"],
        "rejected_commands": len(m["rejected_commands"]),
        "target_m": [round(x, 4) for x in scenario.events[0].move.position],
        "commanded_speed_mps": scenario.events[0].move.speed,
        "force_error_rms_n": {n: round(c["normal_force_error_rms"], 3) for n, c in m["contacts"].items()
                              if robot.effectors[n].kind == "plane"},
        "host": socket.gethostname(), "pid": os.getpid(), "cpu": _cpu_model(),
    }
    out.update(probe.metrics())
    return out


@lru_cache(maxsize=1)
def _cpu_model() -> str:
    """The worker's CPU model (``/proc/cpuinfo``), for the report's caption."""
    try:
        for line in open("/proc/cpuinfo", encoding="utf-8"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


def grid_payload(grid: Grid) -> dict:
    """What a task needs of the grid (plain data: pickled to remote workers by value)."""
    return grid.model_dump(mode="json")
