"""Runs of the shipped scenarios, cached per process, each shared by every test that asserts on it.

:func:`run`: a paper scenario per (scenario, mode), for the closed-loop tests: they assert on the
logs of a :class:`server.runner.ScenarioRunner`: ``desired_log`` and ``measured_log`` (ticks × m,
contact frames, N and N·m), ``base_height`` (m), ``metrics_at_end``.

:func:`kinematic`: a shipped scenario stepped by the retargeting alone, once, for both the
every-tick invariant sweep (``tests/test_shipped_scenarios.py``: the checks of
``tests.test_retargeting.check_tick`` on each tick) and the runner's tests on the same run
(``tests/test_runner.py``: a :class:`Trace`). Under xdist, their tests of one scenario are in one
group (``KINEMATIC_GROUP``) so the run is made once.
"""

from __future__ import annotations

import functools

import numpy as np

from seiko_teleop.controller import load_robot
from seiko_teleop.controller.robots import DEFAULT_ROBOT
from seiko_teleop.server.runner import ScenarioRunner
from seiko_teleop.server.scenario import load_scenario


def robot(name: str = DEFAULT_ROBOT):
    """The robot model of ``name``, loaded once per process."""
    return _robot(name)


@functools.cache
def _robot(name: str):
    return load_robot(name)


KINEMATIC_GROUP = "kinematic_runs"       # the xdist group of the tests that share kinematic() runs


class Trace:
    """on_tick hook recording what the runner's tests look at, every tick: time (s), solver ok,
    desired force (N, contact frame) and position (m, world) and phase of each effector in ``names``."""

    def __init__(self, names=("left_foot", "right_foot", "left_hand")):
        self.names = names
        self.t, self.ok, self.force, self.pos, self.phase = [], [], {n: [] for n in names}, \
            {n: [] for n in names}, {n: [] for n in names}

    def __call__(self, run):
        rt = run.retargeter
        self.t.append(run.time)
        self.ok.append(run.last_report.ok)
        for n in self.names:
            self.force[n].append(rt.desired_wrench(n)[:3].copy())
            self.pos[n].append(rt.effector_pose(n).translation.copy())
            self.phase[n].append(rt.contacts[n].phase)

    def at(self, t):
        return int(np.argmin(np.abs(np.asarray(self.t) - t)))


SHARED_KINEMATIC = ("hand_push", "left_hand_reach", "foot_lift",   # the ones tests/test_runner.py asserts on
                    "g1/foot_lift")                                # and tests/test_g1.py
_KINEMATIC: dict[str, tuple] = {}


def kinematic(scenario: str):
    """``(runner, metrics, trace, checks)`` of one whole kinematic run of a shipped scenario (kept
    for the SHARED_KINEMATIC ones): ``checks`` holds, per tick, ``tests.test_retargeting.check_tick``'s
    violations and ``relaxed`` (the rate limits relaxed that tick)."""
    if scenario in _KINEMATIC:
        return _KINEMATIC[scenario]
    from tests.test_retargeting import check_tick

    rb = robot(load_scenario(scenario).robot)
    trace, checks, prev = Trace(), [], {}

    def on_tick(runner):
        trace(runner)
        rt = runner.retargeter
        tick = check_tick(rb, rt, runner.last_report, prev.get("w", rt.state.wrenches.copy()))
        tick["relaxed"] = runner.last_report.status == "solved_relaxed_rates"
        checks.append(tick)
        prev["w"] = rt.state.wrenches.copy()

    runner = ScenarioRunner(scenario, robot=rb, controller="kinematic", meshes=False)
    out = (runner, runner.run(on_tick=on_tick), trace, checks)
    if scenario in SHARED_KINEMATIC:
        _KINEMATIC[scenario] = out
    return out


@functools.lru_cache(maxsize=16)
def run(scenario: str, mode: str, duration: float | None = None) -> ScenarioRunner:
    """Run a shipped scenario once in ``mode`` (cached; a mid-run controller switch switches to
    ``mode``, see :meth:`server.scenario.Scenario.with_controller`); returns the finished runner."""
    scn = load_scenario(scenario).with_controller(mode)
    runner = ScenarioRunner(scn, robot=robot(scn.robot))
    runner.metrics_at_end = runner.run(duration=duration)
    return runner


def series(runner: ScenarioRunner, effector: str, component: int, source: str = "measured") -> np.ndarray:
    """One wrench component of an effector over the run (N or N·m, contact frame)."""
    sl = runner.pipeline.control.slices[effector]
    log = runner.measured_log if source == "measured" else runner.desired_log
    return log[: runner.tick, sl][:, component]


def times(runner: ScenarioRunner) -> np.ndarray:
    """s, the time of each logged sample (after each tick)."""
    return (np.arange(runner.tick) + 1) * runner.robot.dt


def window(runner: ScenarioRunner, t0: float, t1: float) -> slice:
    """Sample indices with t0 ≤ t < t1 (s)."""
    dt = runner.robot.dt
    return slice(int(round(t0 / dt)), int(round(t1 / dt)))
