"""Runs of the shipped paper scenarios, cached per (scenario, mode) for the closed-loop tests.

Each test module asserts on the logs of a :class:`server.runner.ScenarioRunner`: ``desired_log`` and
``measured_log`` (ticks × m, contact frames, N and N·m), ``base_height`` (m), ``metrics()``.
"""

from __future__ import annotations

import functools

import numpy as np

from controller import load_robot
from server.runner import ScenarioRunner
from server.scenario import load_scenario


@functools.cache
def robot():
    return load_robot()


@functools.lru_cache(maxsize=16)
def run(scenario: str, mode: str, duration: float | None = None) -> ScenarioRunner:
    """Run a shipped scenario once in ``mode`` (cached; a mid-run controller switch switches to
    ``mode``, see :meth:`server.scenario.Scenario.with_controller`); returns the finished runner."""
    runner = ScenarioRunner(load_scenario(scenario).with_controller(mode), robot=robot())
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
