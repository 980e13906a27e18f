"""Run a scenario: events → control pipeline → plant, every ``robot.dt`` (2 ms), as fast as possible.

>>> metrics = ScenarioRunner("left_hand_reach", record_path="out.rrd").run(duration=2.0)

Each tick ``k`` (start time ``t_k = k·dt`` s): the events with ``at ≤ t_k`` are applied (a command
the stack refuses is recorded in ``metrics["rejected_commands"]`` and the run goes on), the pipeline
steps (retargeting, timed with ``time.perf_counter``), the plant executes the joint commands, the
state at ``t_{k+1}`` is recorded, and ``on_tick(runner)`` is called with ``runner.time``
(= ``t_{k+1}``, s), ``runner.retargeter`` and ``runner.last_report`` up to date.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from seiko_teleop.controller import CommandError, Robot, load_robot
from seiko_teleop.controller.dense_qp import SLOW_SOLVE_ITERATIONS
from seiko_teleop.controller.errors import SensorError
from seiko_teleop.controller.estimation import WrenchEstimator, check_measurements
from seiko_teleop.controller.robot import place_on_floor
from seiko_teleop.server.nodes.state import desired_state
from seiko_teleop.server.pipeline import KinematicPlant, SimPlant
from seiko_teleop.server.scenario import RobotInfo, Scenario, ScenarioError, check_scenario, load_scenario
from seiko_teleop.server.session import ControlSession


class ScenarioRunner:
    """Runs one :class:`~server.scenario.Scenario` (an object, a shipped name or a file path).

    ``robot``: a loaded :class:`controller.Robot` (loaded from ``scenario.robot`` if None).
    ``controller``: overrides ``scenario.controller``; modes not in this build raise
    :class:`~server.pipeline.ControllerNotAvailable`. ``record_path``: write a Rerun ``.rrd``.
    ``meshes``: include the robot meshes in the recording.
    """

    def __init__(self, scenario: Scenario | str | Path, robot: Robot | None = None,
                 controller: str | None = None, record_path: str | Path | None = None, *, meshes: bool = True):
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.robot = robot if robot is not None else load_robot(self.scenario.robot)
        gains = self.scenario.controller_gains
        overrides = {k: v for k, v in (("gain_p", gains.gain_p), ("gain_d", gains.gain_d)) if v is not None}
        if overrides:   # a copy of the robot with other controller gains; the caller's robot is untouched
            self.robot = dataclasses.replace(self.robot, control=dataclasses.replace(self.robot.control, **overrides))
        if robot is not None:
            errors = check_scenario(self.scenario, RobotInfo.from_robot(robot))
            if errors:
                raise ScenarioError(errors, self.scenario.source)
        self.mode = controller or self.scenario.controller
        self.physics = self.mode != "kinematic"
        self.plant = SimPlant(self.robot, self.scenario) if self.physics else KinematicPlant()
        self.session = ControlSession(self.robot, self.mode, self.scenario, physics=self.physics, plant=self.plant,
                                      log=self._session_log, every_fault=True)
        self.pipeline = self.session.pipeline
        self.retargeter = self.pipeline.retargeter
        self.pipeline.control.torque_limits_enabled = gains.torque_limits
        self.q_initial = initial_posture(self.robot, self.scenario)
        if self.physics:
            self.plant.reset(self.q_initial)
        self.session.reset(self.q_initial)
        self.record_path = Path(record_path) if record_path is not None else None
        self.meshes = meshes
        self.recorder = None
        self.time = 0.0                  # s, simulated time of the current state
        self.tick = 0
        self.last_report = self.retargeter.last_report
        self.last_output = None
        self.rejected: list[dict] = []
        self.ignored: list[dict] = []
        self.phase_changes = self.session.phase_changes
        self.notes: list[str] = []
        self.failure_list = self.session.failure_list
        self.events_applied = 0
        self._timing, self._iterations = np.zeros(0), np.zeros(0, dtype=int)
        self.window = 2.0                # s, window of the force-tracking metrics
        self._meter = WrenchEstimator(self.robot)   # measured wrenches in the contact frames, for the logs
        self._ran = False

    @property
    def commands(self):
        """The scenario timeline (:class:`server.pipeline.CommandDispatcher`)."""
        return self.session.commands

    @property
    def controller_faults(self) -> int:
        return self.session.controller_faults

    @property
    def failures(self) -> int:
        return self.session.solver_failures

    # --- the loop ---------------------------------------------------------------------------
    def run(self, duration: float | None = None,
            on_tick: Callable[[ScenarioRunner], None] | None = None) -> dict:
        """Run ``duration`` simulated seconds (default: the scenario's); returns the metrics dict."""
        if self._ran:
            raise RuntimeError("a ScenarioRunner runs once; make a new one")
        self._ran = True
        duration = self.scenario.duration if duration is None else float(duration)
        if not np.isfinite(duration) or duration <= 0:
            raise ValueError(f"duration: must be a finite number > 0 s, got {duration}")
        dt = self.robot.dt
        n = int(round(duration / dt))
        self._timing = np.empty(n)
        self._iterations = np.empty(n, dtype=int)
        self._controller_ms = np.zeros(n)
        self._tick_ms = np.zeros(n)
        m = self.robot.wrench_size
        self.desired_log = np.zeros((n, m))      # desired wrenches (contact frames) after each tick
        self.measured_log = np.zeros((n, m))     # measured wrenches, same frames (physics only)
        self.base_height = np.zeros(n)           # m, true base height (physics) or desired
        self._note_static()
        if self.record_path is not None:
            from seiko_teleop.server.recording import Recorder  # Rerun is only needed when recording
            self.recorder = Recorder(self.record_path, self.robot, scenario_yaml=self.scenario.to_yaml(),
                                     world=self.scenario.world, meshes=self.meshes,
                                     recording_name=self.scenario.name, measured=self.physics)
            self.recorder.log_state(0.0, desired_state(self.pipeline.control))
        wall0 = time.perf_counter()
        try:
            stop_at_fall = self.physics and self.scenario.stop_at_fall
            for k in range(n):
                self._tick(k, dt, on_tick)
                if stop_at_fall and self.plant.fell():
                    break
        finally:
            self.wall_time = time.perf_counter() - wall0
            if self.recorder is not None:
                t0 = time.perf_counter()
                self.recorder.close()
                self.record_write_time = time.perf_counter() - t0
        return self.metrics()

    def _tick(self, k: int, dt: float, on_tick) -> None:
        t = k * dt
        for index, event, outcome in self.session.apply_due(t):
            self._count(t, index, event, outcome)
        out = self.session.step(self.plant.measurement, (k + 1) * dt)
        self.plant.step(out)
        self.tick, self.time = k + 1, (k + 1) * dt
        self.last_output, self.last_report = out, out.report
        self._timing[k], self._iterations[k] = out.retargeting_ms, out.report.iterations
        self._controller_ms[k], self._tick_ms[k] = out.controller_ms, out.tick_ms
        control = self.pipeline.control
        self.desired_log[k] = self.retargeter.desired_wrenches()
        truth = None
        if self.physics:
            rotations = {n: c.rotation for n, c in self.retargeter.contacts.items()}
            try:      # a frame the controller will reject is not logged either: the last one is kept
                check_measurements(self.plant.measurement, self.robot)
                self.measured_log[k] = self._meter.update_read(self.plant.measurement, rotations)
            except SensorError:
                self.measured_log[k] = self.measured_log[k - 1] if k else 0.0
            sim = self.plant.sim
            truth = sim.ground_truth() if self.recorder is not None else None
            self.base_height[k] = sim.base_height
        else:
            self.base_height[k] = self.retargeter.state.q[2]
        if self.recorder is not None:
            state = desired_state(self.pipeline.control)
            if truth is not None:
                self.recorder.log_state(self.time, state, out.retargeting_ms,
                                        base_position=truth.base_position, q_display=self.plant.sim.q_pinocchio())
                wrenches = {n: self.measured_log[k, control.slices[n]] for n in self.robot.effectors}
                self.recorder.log_measured(self.time, state, wrenches,
                                           self.plant.measurement.joint_torques, out.controller_ms, out.tick_ms)
            else:
                self.recorder.log_state(self.time, state, out.retargeting_ms)
        if on_tick is not None:
            on_tick(self)

    def _count(self, t: float, index: int, event, outcome) -> None:
        """Record the outcome of a scenario event (the session has logged it)."""
        if isinstance(outcome, CommandError):
            self.rejected.append({"time": t, "event": index, "kind": event.kind, "field": outcome.field,
                                  "message": str(outcome)})
        elif outcome is not None:
            self.ignored.append({"time": t, "event": index, "kind": event.kind, "note": outcome})
        else:
            self.events_applied += 1

    def _truth(self):
        return self.plant.sim.ground_truth()

    def _log(self, text: str, level: str = "INFO", t: float | None = None) -> None:
        if self.recorder is not None:
            self.recorder.text("events", self.time if t is None else t, text, level)

    def _session_log(self, level: str, text: str, t: float) -> None:
        self._log(text, level, t)

    def _note_static(self) -> None:
        if not self.physics:
            if self.scenario.model_error is not None:
                self.notes.append("model_error ignored: no physics in kinematic mode")
            if self.scenario.world:
                self.notes.append("world objects are drawn in the recording only: no physics in kinematic mode")

    # --- results ----------------------------------------------------------------------------
    def metrics(self) -> dict:
        """Results of the run so far (JSON-serialisable; units in the key names or the docs)."""
        rt, ticks = self.retargeter, self.tick
        timing = self._timing[:ticks] if ticks else np.zeros(1)
        contacts = {}
        for name, cfg in self.robot.effectors.items():
            w = rt.desired_wrench(name)
            entry = {"final_desired_force": _floats(w[:3])}
            if cfg.kind == "plane":
                entry["final_desired_torque"] = _floats(w[3:6])
            entry.update(enabled=bool(rt.contacts[name].in_contact), phase=rt.contacts[name].phase.value,
                         override=name in rt.overrides)
            contacts[name] = entry
        effectors = {name: {"final_desired_position": _floats(rt.effector_pose(name).translation),
                            "final_target_position": _floats(rt.target_pose(name).translation)}
                     for name in self.robot.effectors}
        if self.physics:
            window = max(1, int(round(self.window / self.robot.dt)))
            lo = max(0, ticks - window)
            for name in self.robot.effectors:
                sl = self.pipeline.control.slices[name]
                err = (self.measured_log[lo:ticks, sl] - self.desired_log[lo:ticks, sl])[:, :3]
                contacts[name].update(
                    final_measured_force=_floats(self.measured_log[ticks - 1, sl][:3]) if ticks else [0.0] * 3,
                    force_error_rms=_floats(np.sqrt(np.mean(err ** 2, axis=0))) if ticks else [0.0] * 3,
                    force_error_final=_floats(err[-1]) if ticks else [0.0] * 3,
                    normal_force_error_rms=float(np.sqrt(np.mean(err[:, 2] ** 2))) if ticks else 0.0)
        not_reached = self.commands.pending
        notes = list(self.notes)
        if not_reached:
            notes.append(f"{not_reached} event(s) after the end of the run were not applied")
        wall = getattr(self, "wall_time", 0.0)
        return {
            "scenario": self.scenario.name,
            "source": self.scenario.source,
            "robot": self.robot.name,
            "controller": self.mode,                      # the mode the run started in
            "controller_final": self.pipeline.mode,       # the mode at the end (after controller events)
            "sim_time_s": self.time,
            "ticks": ticks,
            "dt_s": self.robot.dt,
            "wall_time_s": wall,
            "realtime_factor": self.time / wall if wall > 0 else 0.0,
            "timing_ms": {"retargeting": _stats(timing), "controller": _stats(self._controller_ms[:ticks]),
                          "tick": _stats(self._tick_ms[:ticks])},
            "qp_iterations": {"median": float(np.median(self._iterations[:ticks])) if ticks else 0.0,
                              "max": int(np.max(self._iterations[:ticks])) if ticks else 0,
                              "slow_ticks": int(np.count_nonzero(self._iterations[:ticks] > SLOW_SOLVE_ITERATIONS))},
            "contacts": contacts,
            "effectors": effectors,
            "base": {"final_position": _floats(rt.state.q[:3])},
            "fell": bool(self.plant.fell()),
            "fall_time_s": self._truth().fall_time if self.physics else None,
            "min_base_height_m": (self._truth().min_base_height if self.physics
                                  else float(self.base_height[:ticks].min()) if ticks else None),
            "window_s": self.window,
            "controller_faults": self.controller_faults,
            "solver_failures": self.failures,
            "solver_failure_list": self.failure_list,
            "rejected_commands": self.rejected,
            "ignored_events": self.ignored,
            "phase_changes": self.phase_changes,
            "events_applied": self.events_applied,
            "events_not_reached": not_reached,
            "notes": notes,
            "recording": str(self.record_path) if self.record_path is not None else None,
            "recording_write_s": getattr(self, "record_write_time", None),
        }


def _stats(a: np.ndarray) -> dict:
    a = a if a.size else np.zeros(1)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(np.max(a)),
            "mean": float(np.mean(a))}


def initial_posture(robot: Robot, scenario: Scenario) -> np.ndarray:
    """The default posture with ``initial.joints`` applied, soles put back on the floor (nq,)."""
    q = robot.q_default.copy()
    for name, angle in scenario.initial.joints.items():
        if name not in robot.joint_names:
            raise ScenarioError([(f"initial.joints.{name}", f"unknown joint {name!r}")], scenario.source)
        i = robot.joint_names.index(name)
        if not robot.position_lower[i] <= angle <= robot.position_upper[i]:
            raise ScenarioError([(f"initial.joints.{name}", f"{angle} rad is outside "
                                  f"[{robot.position_lower[i]:.3f}, {robot.position_upper[i]:.3f}]")], scenario.source)
        q[7 + i] = angle
    supports = [robot.frame_ids[e.name] for e in robot.effectors.values() if e.support]
    return place_on_floor(robot.model, q, supports)


def _floats(v) -> list[float]:
    return [float(x) for x in v]


def run_scenario(scenario, *, controller: str | None = None, record_path=None, duration: float | None = None,
                 robot: Robot | None = None, on_tick=None) -> dict:
    """Convenience: ``ScenarioRunner(...).run(...)``; returns the metrics."""
    return ScenarioRunner(scenario, robot=robot, controller=controller, record_path=record_path).run(duration, on_tick)
