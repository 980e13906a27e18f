"""One control tick, split so that physics and other controllers plug in without a new runner.

A tick of :class:`server.runner.ScenarioRunner` is

1. :class:`CommandDispatcher` — the scenario's events due now → the operator API of
   :class:`controller.Retargeter` (``move``, ``set_contact``, ``push``…);
2. a *pipeline* — estimation → retargeting → controller → joint commands: :class:`Pipeline`, the
   timed stages of :class:`controller.pipeline.ControlPipeline` (modes kinematic, open_loop,
   admittance, seiko);
3. a *plant* — what executes the joint commands: :class:`KinematicPlant` has no physics (the robot
   is the desired state); :class:`SimPlant` is the MuJoCo robot.

Times are simulated seconds; the retargeting time is wall-clock milliseconds (``time.perf_counter``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from seiko_teleop.controller import CommandError, Retargeter, Robot, StepReport
from seiko_teleop.controller.pipeline import MODES, ControlPipeline


class ControllerNotAvailable(ValueError):
    """The requested controller mode cannot run with this plant (e.g. a controller without physics)."""


@dataclass
class TickOutput:
    """What a pipeline hands to the plant for one tick."""

    report: StepReport          # retargeting
    retargeting_ms: float       # wall time of the retargeting stage (ms)
    q_command: np.ndarray       # (n,) joint position command, rad, Pinocchio joint order
    controller_ms: float = 0.0  # wall time of estimation + controller stages (ms)
    tick_ms: float = 0.0        # wall time of the whole control tick (ms)
    controller_ok: bool = True
    controller_status: str = "kinematic"
    controller_error: str | None = None


class Pipeline:
    """The control tick of :class:`controller.pipeline.ControlPipeline`, timed stage by stage.

    The same object runs in the lockstep runner and in the live control node: estimation →
    retargeting → controller, ``step(measurement) → TickOutput``.
    """

    def __init__(self, robot: Robot, mode: str, physics: bool):
        if mode not in MODES:
            raise ControllerNotAvailable(f"controller: unknown mode {mode!r}; one of {', '.join(MODES)}")
        if mode != "kinematic" and not physics:
            raise ControllerNotAvailable(f"controller: {mode!r} needs a robot (physics); use --controller kinematic")
        self.robot = robot
        self.physics = physics
        self.control = ControlPipeline(robot, mode)
        self.retargeter = self.control.retargeter

    @property
    def mode(self) -> str:
        return self.control.mode

    def reset(self, q: np.ndarray, contacts: list[str], normals: dict | None = None) -> None:
        self.control.reset(q, contacts, normals)

    def step(self, measurement=None) -> TickOutput:
        """One control tick (``robot.dt``)."""
        c = self.control
        t0 = time.perf_counter()
        admittance = c.estimate(measurement)
        t1 = time.perf_counter()
        report = c.retarget(admittance)
        t2 = time.perf_counter()
        q_command, tick = c.control(report)
        t3 = time.perf_counter()
        return TickOutput(report, (t2 - t1) * 1e3, q_command, ((t1 - t0) + (t3 - t2)) * 1e3, (t3 - t0) * 1e3,
                          tick.controller_ok, tick.controller_status, tick.controller_error)

    def switch(self, mode: str) -> None:
        """A ``controller`` event: switch mode; the new one starts from the current desired state."""
        if mode != "kinematic" and not self.physics:
            raise CommandError("controller.mode", f"{mode!r} needs physics; this run is kinematic")
        if mode == "kinematic" and self.physics:
            raise CommandError("controller.mode", "'kinematic' is only for runs without physics")
        self.control.set_mode(mode)


class KinematicPlant:
    """No physics: joint commands are not executed anywhere, the robot is the desired state."""

    measurement = None          # what a simulator would hand the next pipeline step
    physics = False

    def step(self, output: TickOutput) -> None:
        """Execute one tick of joint commands (nothing to do without physics)."""

    def fell(self) -> bool:
        return False

    def disturb(self, disturbance, t: float) -> str | None:
        """Apply an external wrench; returns a note when it is ignored (here: always)."""
        return f"disturbance on {disturbance.body!r} ignored: no physics in kinematic mode"


class SimPlant:
    """The MuJoCo robot (:class:`sim.Simulation`): joint commands in, sensor readings out."""

    physics = True

    def __init__(self, robot: Robot, scenario):
        from seiko_teleop.sim import Simulation  # MuJoCo is needed only with physics
        self.sim = Simulation(robot, scenario.world, scenario.model_error)
        self.measurement = None

    def reset(self, q: np.ndarray) -> None:
        self.sim.reset(q)
        self.measurement = self.sim.read_sensors()

    def step(self, output: TickOutput) -> None:
        self.sim.set_joint_commands(output.q_command)
        self.sim.step()
        self.measurement = self.sim.read_sensors()

    def fell(self) -> bool:
        return self.sim.ground_truth().fell

    def disturb(self, disturbance, t: float) -> str | None:
        try:
            self.sim.apply_disturbance(disturbance)
        except ValueError as err:
            raise CommandError("disturbance.body", str(err)) from None
        return None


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
        """Apply a scenario event at ``t`` (s)."""
        return self.apply_action(t, event.kind, event.action)

    def apply_action(self, t: float, kind: str, a) -> str | None:
        """Apply one action (``kind`` one of the scenario actions; ``a`` its model, or the forces
        mapping of ``override_force``) at ``t`` (s) through the Retargeter's operator API."""
        rt = self.retargeter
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
