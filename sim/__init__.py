"""The MuJoCo world: the robot built from the controller's robot description, sensors, environments.

Public API: :class:`Simulation` (commands in, sensor readings out), :func:`build_model` (the MjSpec /
MjModel for inspection), the scenario input types of :mod:`sim.spec`, and the output dataclasses.
"""

from seiko_teleop.sim.model import SimEffector, SimModel, build_model
from seiko_teleop.sim.options import SimOptions
from seiko_teleop.sim.sensors import GroundTruth, SensorReadings
from seiko_teleop.sim.simulation import Simulation
from seiko_teleop.sim.spec import Box, Disturbance, ModelError, Payload, Wall, WorldObject
from seiko_teleop.sim.world import parse_world

__all__ = [
    "Box", "Disturbance", "SimEffector", "GroundTruth", "ModelError", "Payload", "SensorReadings",
    "SimModel", "SimOptions", "Simulation", "Wall", "WorldObject", "build_model", "parse_world",
]
