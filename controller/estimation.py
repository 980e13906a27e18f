"""Measured-signal processing for the controller (paper §IV-F, eqs. 12–14).

Only what a real robot measures enters here: joint positions and torques, contact force/torque
sensors and the IMU. Nothing reads the simulator's ground truth.

- :class:`Measurements`: one tick of sensor readings, in the project convention;
  :func:`check_measurements` rejects a frame that is not finite, of the wrong size, or whose IMU
  quaternion is not a unit one (:class:`~controller.errors.SensorError` naming the field).
- :class:`LowPass`: first-order exponential low-pass.
- :class:`WrenchEstimator`: per contact, the measured wrench in the contact frame, its filtered
  rate ``λ̇_read`` (finite difference + low-pass) and the complementary filter (13)
  ``λ̃ ← α (λ̃ + Δλ_flex) + (1 − α) λ_read``.
- :class:`TorqueLimitAdaptation`: eq. (12), the adapted torque bound with hysteresis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from seiko_teleop.controller.errors import SensorError
from seiko_teleop.controller.robot import Robot
from seiko_teleop.controller.torque_force import torque_force_estimators

#: accepted ‖q‖ of the IMU quaternion (it is normalised before use)
QUATERNION_NORM_TOLERANCE = 0.01


@dataclass
class Measurements:
    """One tick of sensor readings (docs/conventions.md).

    ``wrenches[name]``: plane effectors ``[fx fy fz τx τy τz]`` in the sole frame; point effectors
    ``[fx fy fz]`` in the hand contact frame. All are applied by the environment on the robot.
    """

    time: float                       # s
    joint_positions: np.ndarray       # (n,) rad
    joint_torques: np.ndarray         # (n,) N·m
    wrenches: dict[str, np.ndarray]
    imu_quaternion: np.ndarray        # (4,) xyzw, base orientation in the world
    imu_angular_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad/s, base frame


def check_measurements(m: Measurements, robot: Robot) -> None:
    """Raise :class:`SensorError` naming the first bad field of ``m``; return None if it is usable.

    A non-finite value (NaN, ±inf) would stay in every filter it enters, and from there in the
    controller's QP, for good: a frame is taken whole or not at all. The common case costs one
    sum per array.
    """
    n = robot.n
    arrays = [("joint_positions", m.joint_positions, (n,)), ("joint_torques", m.joint_torques, (n,)),
              ("imu_quaternion", m.imu_quaternion, (4,)), ("imu_angular_velocity", m.imu_angular_velocity, (3,))]
    wrenches = m.wrenches
    for e in robot.effectors.values():
        if e.name not in wrenches:
            raise SensorError(f"measurements.wrenches.{e.name}", "missing")
        arrays.append((f"wrenches.{e.name}", wrenches[e.name], (e.size,)))
    for name, value, shape in arrays:
        if getattr(value, "shape", None) != shape:
            raise SensorError(f"measurements.{name}", f"expected shape {shape}, got {np.shape(value)}")
        if not math.isfinite(value.sum()):
            raise SensorError(f"measurements.{name}", "must be finite (NaN or inf given)")
    norm = math.sqrt(float(m.imu_quaternion @ m.imu_quaternion))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise SensorError("measurements.imu_quaternion", f"not a unit quaternion (norm {norm:.4g})")
    if not math.isfinite(m.time):
        raise SensorError("measurements.time", "must be finite")


def lowpass_alpha(cutoff_hz: float, dt: float) -> float:
    """Weight of the previous value in a first-order low-pass at ``cutoff_hz`` sampled every ``dt``."""
    return math.exp(-2.0 * math.pi * cutoff_hz * dt)


class LowPass:
    """``y ← α y + (1 − α) x``, initialised on the first sample."""

    def __init__(self, cutoff_hz: float, dt: float):
        self.alpha = lowpass_alpha(cutoff_hz, dt)
        self.value: np.ndarray | None = None

    def reset(self, value: np.ndarray | None = None) -> None:
        self.value = None if value is None else np.array(value, float)

    def update(self, x: np.ndarray) -> np.ndarray:
        if self.value is None:
            self.value = np.array(x, float)
        else:
            self.value *= self.alpha
            self.value += (1.0 - self.alpha) * x
        return self.value


class MeasuredKinematics:
    """The robot's kinematics from measured joint positions and the IMU orientation.

    Used to express a hand sensor's force in the world-fixed contact frame. The base position is
    irrelevant for orientations and is left at the origin. :meth:`update` runs the joint forward
    kinematics; an effector frame's placement is computed the first time :meth:`rotation` asks for
    it after an update (the same values as ``framesForwardKinematics``; the other frames of
    ``data.oMf`` are not updated).
    """

    def __init__(self, robot: Robot):
        self.robot = robot
        self.data = robot.model.createData()
        self.q = robot.q_default.copy()
        self._fresh: set[int] = set()       # frame ids placed since the last update

    def update(self, m: Measurements) -> None:
        quat = self.q[3:7]
        quat[:] = m.imu_quaternion
        norm = math.sqrt(float(quat @ quat))           # 1 within 1 % once check_measurements passed
        if norm > 0.0:
            quat /= norm
        self.q[7:] = m.joint_positions
        pin.forwardKinematics(self.robot.model, self.data, self.q)
        self._fresh.clear()

    def rotation(self, name: str) -> np.ndarray:
        """World rotation of an effector frame (measured)."""
        fid = self.robot.frame_ids[name]
        if fid not in self._fresh:
            pin.updateFramePlacement(self.robot.model, self.data, fid)
            self._fresh.add(fid)
        return self.data.oMf[fid].rotation


class WrenchEstimator:
    """Measured contact wrenches in the controller's frames, their rate, and the filter (13)."""

    def __init__(self, robot: Robot):
        self.robot = robot
        dt, c = robot.dt, robot.control
        self.dt = dt
        self.alpha = lowpass_alpha(c.complementary_cutoff_hz, dt)
        self.slices = robot.wrench_slices()
        m = robot.wrench_size
        self.read = np.zeros(m)       # λ_read, contact frames
        self.rate = np.zeros(m)       # λ̇_read, filtered (N/s)
        self.filtered = np.zeros(m)   # λ̃_read, complementary filter
        self._rate_lp = LowPass(c.derivative_cutoff_hz, dt)
        self._previous: np.ndarray | None = None
        self._filter_ready = (False,) * len(robot.effectors)   # per effector: filter ran last tick
        self._sizes = [e.size for e in robot.effectors.values()]
        self._masks: dict[tuple[bool, ...], np.ndarray] = {}
        #: (name, slice of ``read``, is a point contact) per effector, config order
        self._layout = [(e.name, self.slices[e.name], e.kind == "point") for e in robot.effectors.values()]
        self.kinematics = MeasuredKinematics(robot)
        #: point effectors whose force comes from joint torques instead of their F/T reading
        self.torque_force = torque_force_estimators(robot)

    def reset(self) -> None:
        self._previous = None
        self._rate_lp.reset()
        self.rate[:] = 0.0
        self._filter_ready = (False,) * len(self._sizes)

    def update_read(self, m: Measurements, rotations: dict[str, np.ndarray]) -> np.ndarray:
        """Only express the measured wrenches in the contact frames (``self.read``, m,); no filtering."""
        self.kinematics.update(m)
        wrenches, read, from_torques = m.wrenches, self.read, self.torque_force
        for name, sl, point in self._layout:
            if point:   # hand frame → world → contact frame: C_kᵀ (R_hand f)
                f = (from_torques[name].estimate(self.kinematics.q, m.joint_torques) if name in from_torques
                     else wrenches[name])
                read[sl] = rotations[name].T @ (self.kinematics.rotation(name) @ f)
            else:
                read[sl] = wrenches[name]
        return read

    def update(self, m: Measurements, rotations: dict[str, np.ndarray], predicted_change: np.ndarray,
               in_contact: np.ndarray, blend: bool) -> None:
        """Read the sensors, differentiate, and run the complementary filter.

        ``rotations[name]``: world rotation of each point contact frame. ``predicted_change`` is the
        controller's ``Δλ_flex = dt·λ̇_flex`` of the previous tick (m,). ``blend=False`` (no
        integrating controller) makes the filter pass the measurement through.

        Per effector, in contact with the filter running since the previous tick:
        ``λ̃_read ← α (λ̃_read + Δλ_flex) + (1 − α) λ_read``; otherwise ``λ̃_read ← λ_read`` (and the
        filter runs from the next tick on while the contact stays enabled).
        """
        read = self.update_read(m, rotations)
        if self._previous is None:
            self._previous = read.copy()
        self.rate[:] = self._rate_lp.update((read - self._previous) / self.dt)
        self._previous[:] = read
        a, f = self.alpha, self.filtered
        contact = tuple(in_contact.tolist() if isinstance(in_contact, np.ndarray) else map(bool, in_contact))
        running = tuple(r and c for r, c in zip(self._filter_ready, contact)) if blend else (False,) * len(contact)
        if all(running):
            f += predicted_change
            f *= a
            f += (1.0 - a) * read
        elif any(running):
            mask = self._masks.get(running)
            if mask is None:     # per-component mask of the running filters, one per contact set
                mask = self._masks[running] = np.repeat(running, self._sizes)
            blended = a * (f + predicted_change) + (1.0 - a) * read
            np.copyto(f, np.where(mask, blended, read))
        else:
            f[:] = read
        self._filter_ready = contact


class TorqueLimitAdaptation:
    """Eq. (12): per joint, an adapted torque bound ``τ̃max`` for the controller QP.

    ``τmax`` is the absolute bound (N·m). When the measured torque exceeds it, the bound is clamped
    to the predicted flexible torque plus ``margin`` (so ``τ_flex`` cannot creep further); once the
    measurement is below ``τmax − low_margin`` the bound relaxes by ``recovery_rate·dt`` per tick,
    never above ``τmax``. ``limit`` is changed by :meth:`update` and :meth:`reset` only.
    """

    def __init__(self, tau_max: np.ndarray, margin: float, low_margin: np.ndarray, recovery_rate: float,
                 dt: float):
        self.tau_max = np.array(tau_max, float)
        self.margin = margin
        self.low_margin = np.broadcast_to(np.asarray(low_margin, float), self.tau_max.shape).copy()
        self.step = recovery_rate * dt
        self.limit = self.tau_max.copy()
        self._at_max = True          # every bound at τmax: only a measured excess can change ``limit``

    def reset(self) -> None:
        self.limit[:] = self.tau_max
        self._at_max = True

    def update(self, tau_read: np.ndarray, tau_flex: np.ndarray) -> np.ndarray:
        """Advance one tick with measured ``tau_read`` and predicted ``tau_flex`` (N·m); returns τ̃max.

        Per joint: if ``|τ_read| > τmax`` and ``τ̃max > |τ_flex| + ε1``: ``τ̃max ← |τ_flex| + ε1``; else if
        ``|τ_read| < τmax − ε3`` and ``τ̃max < τmax``: ``τ̃max ← τ̃max + ε2``; then ``τ̃max ≤ τmax``.
        """
        read = np.abs(tau_read)
        high = read > self.tau_max
        if self._at_max and not high.any():
            return self.limit        # nothing exceeds and nothing to relax: τ̃max = τmax stays
        flex = np.abs(tau_flex)
        over = high & (self.limit > flex + self.margin)
        relax = ~over & (read < self.tau_max - self.low_margin) & (self.limit < self.tau_max)
        self.limit = np.where(over, flex + self.margin, self.limit)
        self.limit = np.where(relax, self.limit + self.step, self.limit)
        np.minimum(self.limit, self.tau_max, out=self.limit)
        self._at_max = bool((self.limit == self.tau_max).all())
        return self.limit
