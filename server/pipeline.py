"""One control tick, split so that physics and other controllers plug in without a new runner.

A tick of :class:`server.runner.ScenarioRunner` is

1. :class:`CommandDispatcher` — the scenario's events due now → the operator API of
   :class:`controller.Retargeter` (``move``, ``set_contact``, ``push``…);
2. a *pipeline* — retargeting → (controller) → joint commands. :class:`KinematicPipeline` is the
   retargeting alone: its joint command is the desired posture. The SEIKO controller and the
   admittance baseline become other pipelines registered in :data:`PIPELINES`;
3. a *plant* — what executes the joint commands. :class:`KinematicPlant` has no physics (the robot
   is the desired state); a ``sim.Simulation`` wrapper becomes another plant.

Times are simulated seconds; the retargeting time is wall-clock milliseconds (``time.perf_counter``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from controller import CommandError, Retargeter, Robot, StepReport


class ControllerNotAvailable(ValueError):
    """The requested controller mode is not part of this build."""


@dataclass
class TickOutput:
    """What a pipeline hands to the plant for one tick."""

    report: StepReport
    retargeting_ms: float       # wall time of ``Retargeter.step`` (ms)
    q_command: np.ndarray       # (n,) joint position command, rad, Pinocchio joint order


class KinematicPipeline:
    """Commands → retargeting; no controller. The desired state is the robot's state."""

    mode = "kinematic"

    def __init__(self, robot: Robot):
        self.robot = robot
        self.retargeter = Retargeter(robot)

    def step(self, measurement=None) -> TickOutput:
        """One retargeting tick (``robot.dt``); ``measurement`` is unused without physics."""
        t0 = time.perf_counter()
        report = self.retargeter.step()
        elapsed = (time.perf_counter() - t0) * 1e3
        return TickOutput(report, elapsed, self.retargeter.state.q[7:].copy())

    def switch(self, mode: str) -> None:
        """A ``controller`` event: only the current mode exists in this build."""
        if mode != self.mode:
            raise CommandError("controller.mode", f"controller {mode!r} is not available in the "
                               f"kinematic-only build (available: {', '.join(PIPELINES)})")


PIPELINES: dict[str, type] = {"kinematic": KinematicPipeline}


def make_pipeline(mode: str, robot: Robot):
    """The pipeline of controller ``mode``; :class:`ControllerNotAvailable` for modes not built yet."""
    if mode not in PIPELINES:
        raise ControllerNotAvailable(
            f"controller: {mode!r} is not available in the kinematic-only build (available: "
            f"{', '.join(PIPELINES)}); run with --controller kinematic")
    return PIPELINES[mode](robot)


class KinematicPlant:
    """No physics: joint commands are not executed anywhere, the robot is the desired state."""

    measurement = None          # what a simulator would hand the next pipeline step

    def step(self, output: TickOutput) -> None:
        """Execute one tick of joint commands (nothing to do without physics)."""

    def fell(self) -> bool:
        return False

    def disturb(self, disturbance, t: float) -> str | None:
        """Apply an external wrench; returns a note when it is ignored (here: always)."""
        return f"disturbance on {disturbance.body!r} ignored: no physics in kinematic mode"


@dataclass
class Stream:
    """A velocity event being streamed: renewed every tick until ``until`` (s)."""

    effector: str
    linear: np.ndarray          # m/s, world
    angular: np.ndarray         # rad/s, world
    until: float


class CommandDispatcher:
    """Applies the scenario's events in time order through the Retargeter's operator API.

    :meth:`apply` raises :class:`~controller.errors.CommandError` when the stack refuses a command
    (the state is then unchanged) and returns a note when an event is deliberately ignored.
    """

    def __init__(self, scenario, retargeter: Retargeter, pipeline, plant):
        self.retargeter, self.pipeline, self.plant = retargeter, pipeline, plant
        self.timeline = scenario.timeline()
        self.next = 0
        self.streams: dict[str, Stream] = {}

    def due(self, t: float) -> list:
        """``(index, event)`` pairs whose time ``at`` ≤ ``t`` (s) not yet handed out."""
        out = []
        while self.next < len(self.timeline) and self.timeline[self.next][1].at <= t + 1e-9:
            out.append(self.timeline[self.next])
            self.next += 1
        return out

    @property
    def pending(self) -> int:
        return len(self.timeline) - self.next

    def apply(self, t: float, event) -> str | None:
        rt, a, kind = self.retargeter, event.action, event.kind
        if kind == "move":
            rt.move(a.effector, position=a.position, delta=a.delta, orientation=a.orientation, speed=a.speed,
                    angular_speed=a.angular_speed)
            self.streams.pop(a.effector, None)      # a goal replaces a streamed velocity
        elif kind == "velocity":
            rt.set_velocity(a.effector, a.linear, a.angular)
            self.streams[a.effector] = Stream(a.effector, np.array(a.linear), np.array(a.angular), t + a.duration)
        elif kind == "contact":
            rt.set_contact(a.effector, a.enabled, normal=a.normal)
        elif kind == "push":
            rt.push(a.effector, a.normal_force)
        elif kind == "override_force":
            rt.override_force(dict(a))
        elif kind == "controller":
            self.pipeline.switch(a.mode)
        elif kind == "disturbance":
            return self.plant.disturb(a, t)
        return None

    def renew_streams(self, t: float) -> None:
        """Keep velocity events alive until their end, then stop them (zero twist)."""
        for name, s in list(self.streams.items()):
            if t < s.until - 1e-9:
                self.retargeter.set_velocity(name, s.linear, s.angular)
            else:
                self.retargeter.set_velocity(name, np.zeros(3), np.zeros(3))
                del self.streams[name]


def describe(event) -> str:
    """A one-line human description of an event (for logs)."""
    a = event.action
    if event.kind == "override_force":
        return "override_force " + ", ".join(f"{k}={list(v)}" for k, v in a.items())
    if event.kind == "disturbance":
        return f"disturbance {a.body} force={list(a.force)} torque={list(a.torque)} for {a.duration} s"
    fields = a.model_dump(exclude_none=True) if hasattr(a, "model_dump") else a
    return f"{event.kind} " + " ".join(f"{k}={v}" for k, v in fields.items())
