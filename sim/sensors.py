"""Sensor readings in the controller's convention (docs/conventions.md), converted once, here.

MuJoCo's force/torque sensors report ``cfrc_int`` of the site's body: the wrench its **parent
applies on it** (so on the whole subtree below it), expressed in the site frame, torque about the
site. In statics that is minus (environment wrench + weight of the subtree). The project wants the
wrench applied *by the environment on the robot* as an F/T sensor sees it, so:

- feet (``plane``): ``w_site = −[force; torque]`` of the sensor site at the ankle F/T frame
  (``ft_sensor_frame``), then moved to the sole frame: ``f = R f_s``, ``τ = R τ_s + p × R f_s`` with
  ``(R, p)`` the site's placement in the sole frame. It misses the weight of the links below the
  sensor (the foot), like a real ankle sensor.
- hands (``point``): ``f = −force`` of the site on the massless contact body centred on the hand
  contact frame, in that frame: exactly the contact force on the hand sphere (the gripper's own
  weight and a payload, which hang on the wrist link, are not seen).
- IMU: ``framequat`` of the base site ``[w x y z]`` → ``[x y z w]``; ``gyro`` in the base frame.

Every reading comes from the same MuJoCo forward pass: the state at the start of the last physics
step (``SensorReadings.time``), one physics step before :attr:`Simulation.time`.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from seiko_teleop.server.rotations import wxyz_to_xyzw  # the MuJoCo border's reordering (NumPy only)
from seiko_teleop.sim.model import SimModel


@dataclass
class SensorReadings:
    """What the robot's own sensors give, in the project's conventions (SI units)."""

    time: float                           # s, when the state was sampled
    joint_positions: np.ndarray           # (n,) rad, Pinocchio joint order
    joint_velocities: np.ndarray          # (n,) rad/s
    joint_torques: np.ndarray             # (n,) N·m, actuator torque along the joint axis
    wrenches: dict[str, np.ndarray]       # effector -> (6,) [fx fy fz τx τy τz] sole frame | (3,) hand frame
    imu_quaternion: np.ndarray            # (4,) base orientation, xyzw
    imu_angular_velocity: np.ndarray      # (3,) rad/s, in the base frame

    def stacked_wrenches(self, order: list[str]) -> np.ndarray:
        """The wrenches stacked in ``order`` (use the robot's effector order)."""
        return np.concatenate([self.wrenches[name] for name in order])


@dataclass
class GroundTruth:
    """The true state, for logging and fall detection only (the controller never reads it)."""

    time: float                           # s
    base_position: np.ndarray             # (3,) m, world
    base_quaternion: np.ndarray           # (4,) xyzw
    com: np.ndarray                       # (3,) m, whole-robot centre of mass (payload included)
    fell: bool
    fall_time: float | None               # s
    fall_reason: str | None
    min_base_height: float                # m, lowest base height since reset


def _skew(p: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])


def as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """``idx`` as a slice when it is a contiguous increasing run (a view, no copy), else itself."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


class SensorReader:
    """Reads :class:`SensorReadings` out of ``MjData`` with precomputed addresses and maps.

    All effector sensors are read with one gather and one block-diagonal matrix product; the
    per-effector wrenches are views of that product (a new array per reading)."""

    def __init__(self, sm: SimModel):
        self.sm = sm
        self._pos = as_slice(np.array([sm.sensor_slice(f"jointpos_{j}").start for j in sm.joint_names]))
        self._vel = as_slice(np.array([sm.sensor_slice(f"jointvel_{j}").start for j in sm.joint_names]))
        self._act = as_slice(np.asarray(sm.actuator_ids))
        self._quat = sm.sensor_slice("imu_quat")
        self._gyro = sm.sensor_slice("imu_gyro")
        #: per effector: (name, sensordata indices, matrix mapping them to the reading)
        self._eff: list[tuple[str, np.ndarray, np.ndarray]] = []
        for name, info in sm.effectors.items():
            fs = sm.sensor_slice(f"{name}_force")
            idx = np.arange(fs.start, fs.stop)
            if info.kind == "plane":
                ts = sm.sensor_slice(f"{name}_torque")
                idx = np.concatenate([idx, np.arange(ts.start, ts.stop)])
                R, p = info.frame_from_site.rotation, info.frame_from_site.translation
                A = np.zeros((6, 6))                  # wrench at the site -> wrench at the sole origin
                A[:3, :3] = R
                A[3:, 3:] = R
                A[3:, :3] = _skew(p) @ R
            else:
                A = np.eye(3)
            self._eff.append((name, idx, -A))         # minus: parent-on-child -> environment-on-robot
        # the same maps stacked: reading = A_all @ sensordata[idx_all], effector k in rows spans[k]
        sizes = [len(idx) for _, idx, _ in self._eff]
        self._idx_all = np.concatenate([idx for _, idx, _ in self._eff]) if self._eff else np.zeros(0, int)
        self._A_all = np.zeros((sum(sizes), sum(sizes)))
        self._spans: list[tuple[str, slice]] = []
        r = 0
        for (name, _, A), k in zip(self._eff, sizes):
            self._A_all[r:r + k, r:r + k] = A
            self._spans.append((name, slice(r, r + k)))
            r += k

    def wrench(self, sensordata: np.ndarray, name: str) -> np.ndarray:
        for e_name, idx, A in self._eff:
            if e_name == name:
                return A @ sensordata[idx]
        raise KeyError(name)

    def read(self, d: mujoco.MjData, time: float) -> SensorReadings:
        sd = d.sensordata
        q = sd[self._quat]
        w = self._A_all @ sd[self._idx_all]
        return SensorReadings(
            time=time,
            joint_positions=sd[self._pos].copy(),
            joint_velocities=sd[self._vel].copy(),
            joint_torques=d.actuator_force[self._act].copy(),
            wrenches={name: w[sl] for name, sl in self._spans},
            imu_quaternion=wxyz_to_xyzw(q),
            imu_angular_velocity=sd[self._gyro].copy(),
        )
