"""The robot as the UI knows it: built from the bus alone (``P/robot/info``, ``P/control/info``).

The kinematics are Pinocchio's model of the URDF text the robot node sends, with a free-flyer base
(the joint order of the project's ``q``); the effector frames are placed on their joints as the
description gives them; the menus and bounds come from the control node's description. Nothing
here reads the project's robot configs, scenarios or simulator.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from pydantic import ValidationError

from seiko_teleop.server.messages import ControlInfo, EffectorInfo, RobotDescription
from seiko_teleop.server.rotations import xyzw_to_matrix

log = logging.getLogger("web")


@dataclass
class RobotView:
    """``model``: Pinocchio model (``q`` in the project's layout); ``effectors`` in config order;
    ``frames``: effector → (joint id, placement in that joint's frame)."""

    name: str
    model: pin.Model
    urdf: str
    meshes: list[str]
    joint_names: list[str]
    effectors: dict[str, EffectorInfo]
    frames: dict[str, tuple[int, pin.SE3]]
    q_default: np.ndarray
    modes: list[str]
    scenarios: list[str]
    max_speed: float                 # m/s

    @classmethod
    def from_messages(cls, info: RobotDescription, control: ControlInfo) -> RobotView:
        desc = info.model
        model = pin.buildModelFromXML(desc.urdf, pin.JointModelFreeFlyer())
        names = [model.names[j] for j in range(2, model.njoints)]
        if names != info.joint_names:
            raise ValueError("P/robot/info: model.urdf's joints differ from joint_names")
        frames = {}
        for name, f in desc.frames.items():
            if not model.existJointName(f.joint):
                raise ValueError(f"P/robot/info: model.frames.{name}.joint: no joint {f.joint!r} in the URDF")
            frames[name] = (model.getJointId(f.joint), pin.SE3(xyzw_to_matrix(f.quaternion), np.asarray(f.position)))
        return cls(name=info.robot, model=model, urdf=desc.urdf, meshes=list(desc.meshes), joint_names=names,
                   effectors={e.name: e for e in info.effectors}, frames=frames,
                   q_default=np.asarray(desc.q_default, float), modes=list(control.modes),
                   scenarios=list(control.scenarios), max_speed=control.max_speed)

    def frame_poses(self, data: pin.Data) -> dict[str, pin.SE3]:
        """World placement of each effector frame, after ``pinocchio.forwardKinematics`` on ``data``."""
        return {n: data.oMi[j] * M for n, (j, M) in self.frames.items()}


def fetch_robot(bus, timeout: float = 60.0, period: float = 0.5) -> RobotView:
    """Ask the robot and control nodes for their descriptions until both answer (``timeout`` s)."""
    deadline = time.monotonic() + timeout
    info = control = None
    while True:
        info = info or _parse(RobotDescription, bus.query_json(bus.keys.robot_info, timeout=2.0))
        control = control or _parse(ControlInfo, bus.query_json(bus.keys.control_info, timeout=2.0))
        if info is not None and control is not None:
            return RobotView.from_messages(info, control)
        if time.monotonic() > deadline:
            missing = [k for k, v in (("P/robot/info", info), ("P/control/info", control)) if v is None]
            raise TimeoutError(f"no answer on {', '.join(missing)} within {timeout:g} s")
        time.sleep(period)


def _parse(model, raw):
    """The message, or ``None`` (no answer, an error reply, or a payload the model refuses: logged)."""
    if not isinstance(raw, dict) or raw.get("ok") is False:
        return None
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        log.warning("%s refused: %s", model.__name__, exc)
        return None
