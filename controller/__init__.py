"""SEIKO control mathematics: robot description, contacts, retargeting, controller. Pure: numpy,
pinocchio and proxsuite only; no I/O in the loop, no clocks, no globals."""

from controller.errors import CommandError, SeikoError, SolverError
from controller.robot import EffectorConfig, Robot, load_robot
from controller.switching import Phase
from controller.teleop import Retargeter, StepReport

__all__ = ["CommandError", "EffectorConfig", "Phase", "Retargeter", "Robot", "SeikoError", "SolverError",
           "StepReport", "load_robot"]
