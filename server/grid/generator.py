"""Reaching sequences of a grid: seeded far targets and the scenario of each run.

Targets: trial ``i`` of a grid with seed ``s`` draws its target from ``numpy.random.default_rng([s, i])``,
uniform in the grid's ``sequence.targets`` box (world frame, m). The draw depends on ``(s, i)`` only:
every cell and every mode of a grid reaches to the same ten targets, and a grid with fewer trials
reaches to the first ones of the same list.

Scenario of a run (all keys of an ordinary scenario file, ``docs/scenarios.md``): the grid's base
``scenario`` keys with the two axes applied, the mode's controller and torque-limit switch,
``stop_at_fall: true``, and two ``move`` events: at ``start`` to the target, and ``distance/speed
+ hold`` s later back to the effector's start position (from the robot's default posture).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from seiko_teleop.server.grid.spec import Grid
from seiko_teleop.server.scenario import RobotInfo, Scenario, ScenarioError, parse_scenario


def far_targets(grid: Grid, trials: int | None = None) -> np.ndarray:
    """(trials, 3) world positions (m), one per trial; deterministic per ``grid.seed``."""
    box = grid.sequence.targets
    lo = np.array([box.x[0], box.y[0], box.z[0]])
    hi = np.array([box.x[1], box.y[1], box.z[1]])
    n = grid.trials if trials is None else trials
    return np.array([lo + (hi - lo) * np.random.default_rng([grid.seed, i]).random(3) for i in range(n)])


def effector_start(robot, effector: str) -> np.ndarray:
    """World position (m) of ``effector`` in the robot's default posture (the run's initial state)."""
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.q_default)
    return data.oMf[robot.frame_ids[robot.effector(effector).name]].translation.copy()


@dataclass(frozen=True)
class Run:
    """One run of the grid: a mode, a cell (axis values in the file's units) and a trial."""

    mode: str
    row: float
    column: float
    trial: int

    def key(self, grid: Grid, code_version: str) -> dict:
        """The results-file key of this run."""
        return {"grid": grid.name, "mode": self.mode, grid.rows.name: self.row, grid.columns.name: self.column,
                "trial": self.trial, "seed": grid.seed, "code_version": code_version}


def runs(grid: Grid) -> list[Run]:
    """Every run of the grid, in the order modes × rows × columns × trials."""
    return [Run(m.name, float(r), float(c), t) for m in grid.modes for r in grid.rows.values
            for c in grid.columns.values for t in range(grid.trials)]


def scenario_data(grid: Grid, run: Run, start: np.ndarray, target: np.ndarray) -> dict:
    """The scenario document (a dict, as a YAML file would give) of ``run`` reaching ``target``."""
    params = grid.parameters(run.row, run.column)
    seq, scn = params["sequence"], params["scenario"]
    mode = grid.mode(run.mode)
    speed = float(seq["speed"])
    distance = float(np.linalg.norm(target - start))
    back_at = seq["start"] + distance / speed + seq["hold"]
    gains = dict(scn.get("controller_gains", {}))
    gains["torque_limits"] = mode.torque_limits
    scn.update(
        name=f"{grid.name}/{run.mode}/{grid.rows.name}={run.row:g}/{grid.columns.name}={run.column:g}/trial={run.trial}",
        description=f"grid {grid.name}: reach {seq['effector']} to {np.round(target, 3).tolist()} m and back",
        duration=round(back_at + distance / speed + seq["settle"], 6),
        controller=mode.controller, controller_gains=gains, stop_at_fall=True,
        events=[{"at": float(seq["start"]), "move": {"effector": seq["effector"], "position": target.tolist(),
                                                     "speed": speed}},
                {"at": round(back_at, 6), "move": {"effector": seq["effector"], "position": start.tolist(),
                                                   "speed": speed}}])
    return scn


def build_scenario(grid: Grid, run: Run, robot, info: RobotInfo | None = None) -> Scenario:
    """The validated :class:`Scenario` of one run on ``robot``."""
    start = effector_start(robot, grid.sequence.effector)
    target = far_targets(grid, run.trial + 1)[run.trial]
    return parse_scenario(scenario_data(grid, run, start, target), info or RobotInfo.from_robot(robot),
                          source=f"{grid.name}: {run}")


def planned_duration(grid: Grid, run: Run, start: np.ndarray, targets: np.ndarray) -> float:
    """s, simulated time of ``run`` if the robot does not fall (an upper bound of its cost)."""
    seq = grid.parameters(run.row, run.column)["sequence"]
    distance = float(np.linalg.norm(targets[run.trial] - start))
    return seq["start"] + 2.0 * distance / float(seq["speed"]) + seq["hold"] + seq["settle"]


def check_grid(grid: Grid, source: str | None = None) -> None:
    """Build and validate one scenario per cell and mode (trial 0) on the grid's robot; raises
    :class:`ScenarioError` with the first cell's errors, named by cell."""
    from seiko_teleop.controller.robot import RobotConfigError

    try:
        robot = grid.load_robot()
    except RobotConfigError as exc:   # a robot_config the robot's config parser refuses
        raise ScenarioError([("robot_config", str(exc))], source) from None
    info = RobotInfo.from_robot(robot)
    start = effector_start(robot, grid.sequence.effector) if grid.sequence.effector in robot.effectors else None
    if start is None:
        raise ScenarioError([("sequence.effector", f"unknown effector {grid.sequence.effector!r}; known: "
                              f"{', '.join(robot.effectors)}")], source)
    target = far_targets(grid, 1)[0]
    for mode in grid.modes:
        for r in grid.rows.values:
            for c in grid.columns.values:
                run = Run(mode.name, float(r), float(c), 0)
                try:
                    parse_scenario(scenario_data(grid, run, start, target), info)
                except ScenarioError as exc:
                    where = f"{grid.rows.name}={r:g}, {grid.columns.name}={c:g}, mode {mode.name}"
                    raise ScenarioError([(f"cell {where}: {k}" if k else f"cell {where}", m) for k, m in exc.errors],
                                        source) from None
