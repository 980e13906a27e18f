"""SEIKO control mathematics: robot description, contacts, retargeting, controller. Pure: numpy,
pinocchio, proxsuite and numba only; no I/O in the loop, no clocks, no globals. Installed as
``seiko_teleop.controller``.

To run SEIKO in your own loop (``examples/own_loop.py``)::

    robot = load_robot()                                  # the default robot config
    q0 = place_on_floor(robot.model, robot.q_default, [robot.frame_ids["left_foot"], robot.frame_ids["right_foot"]])
    pipeline = ControlPipeline(robot, "seiko")
    pipeline.reset(q0, ["left_foot", "right_foot"])
    pipeline.retargeter.set_target("left_hand", pose)     # or .move(...), .set_contact(...), .push(...)
    theta, report = pipeline.tick(Measurements(...))      # every robot.dt: joint position commands (rad)
"""

from seiko_teleop.controller.errors import CommandError, SeikoError, SensorError, SolverError
from seiko_teleop.controller.estimation import Measurements
from seiko_teleop.controller.pipeline import MODES, ControlPipeline, TickReport
from seiko_teleop.controller.robot import EffectorConfig, Robot, load_robot, place_on_floor
from seiko_teleop.controller.seiko_controller import SeikoController
from seiko_teleop.controller.switching import Phase
from seiko_teleop.controller.teleop import Retargeter, StepReport

__all__ = ["MODES", "CommandError", "ControlPipeline", "EffectorConfig", "Measurements", "Phase", "Retargeter",
           "Robot", "SeikoController", "SeikoError", "SensorError", "SolverError", "StepReport", "TickReport",
           "load_robot", "place_on_floor"]
