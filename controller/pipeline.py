"""One control tick, the same for the lockstep runner and the live service (paper Fig. 2).

sensors → estimation → (free-effector admittance) → retargeting → controller → joint commands

Modes: ``kinematic`` (no robot: the retargeted posture is the output), ``open_loop`` (retargeted
joint positions straight to the servos), ``admittance`` (the effector-admittance baseline) and
``seiko`` (SEIKO Controller). A controller solver failure holds the last safe command and is
reported; the retargeting has its own defined failure behaviour (:class:`Retargeter`). A sensor
frame that :func:`~controller.estimation.check_measurements` rejects updates nothing: a closed-loop
controller holds its last command for that tick (status ``sensor_fault``), the retargeting goes on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from seiko_teleop.controller.admittance import EffectorAdmittance, free_effector_twist
from seiko_teleop.controller.errors import CommandError, SensorError, SolverError
from seiko_teleop.controller.estimation import (
    LowPass,
    Measurements,
    TorqueLimitAdaptation,
    WrenchEstimator,
    check_measurements,
)
from seiko_teleop.controller.robot import Robot
from seiko_teleop.controller.seiko_controller import SeikoController
from seiko_teleop.controller.teleop import Retargeter, StepReport

MODES = ("kinematic", "open_loop", "admittance", "seiko")
#: the modes that command a robot (the live service's), the closed-loop SEIKO Controller first
ROBOT_MODES = tuple(m for m in reversed(MODES) if m != "kinematic")
#: s, over which a switch to open_loop or admittance blends the command step away (the reference
#: implementation ramps its output over 2 s too)
TRANSFER_TIME = 2.0


@dataclass
class TickReport:
    """What one control tick did."""

    retargeting: StepReport
    controller_ok: bool
    controller_status: str
    controller_error: str | None = None


class ControlPipeline:
    """Estimation, retargeting and the selected controller; ``tick(measurements) → θcmd``."""

    def __init__(self, robot: Robot, mode: str = "seiko"):
        self.robot = robot
        self.retargeter = Retargeter(robot)
        self.estimator = WrenchEstimator(robot)
        self.controller = SeikoController(robot)
        self.baseline = EffectorAdmittance(robot)
        c = robot.control
        tau_max = robot.controller_torque_ratio * robot.effort_limit
        self.torque_limits = TorqueLimitAdaptation(tau_max, c.torque_margin, c.torque_low_margin * robot.effort_limit,
                                                   c.torque_recovery_rate, robot.dt)
        self.torque_filter = LowPass(c.torque_filter_hz, robot.dt)
        self.slices = robot.wrench_slices()
        self.command = robot.q_default[7:].copy()
        self.controller_faults = 0
        self.sensor_faults = 0          # sensor frames rejected (each held the command one tick)
        self._sensor_error: str | None = None
        self.torque_limits_enabled = True
        self._zero_wrench = np.zeros(robot.wrench_size)
        self._predicted = np.zeros(robot.wrench_size)      # Δλ_flex = dt·λ̇_flex handed to the estimator
        self._no_torque_bound = np.full(robot.n, 1e6)      # N·m, torque limits disabled
        self._closed = False
        self._transfer_from: np.ndarray | None = None     # command in force at a switch still being blended
        self._transfer_ratio = 0.0
        self.mode = "kinematic"
        self.set_mode(mode)

    # --- mode and reset ---------------------------------------------------------------------
    def reset(self, q: np.ndarray, contacts: list[str], normals: dict | None = None) -> None:
        self.retargeter.reset(q, contacts, normals)
        self.estimator.reset()
        self.torque_limits.reset()
        self.torque_filter.reset()
        st = self.retargeter.state
        self.command = st.q[7:].copy()
        if self.robot.control.initial_command == "flexible":
            self.command += st.torques / self.robot.stiffness
        self._start_mode()
        self._transfer_from = None             # nothing to blend from after a reset

    def set_mode(self, mode: str) -> None:
        """Switch controller mode; the new one starts from the current retargeted state."""
        if mode not in MODES:
            raise CommandError("controller.mode", f"unknown mode {mode!r}; one of {', '.join(MODES)}")
        self.mode = mode
        self._start_mode()

    def _start_mode(self) -> None:
        """Bumpless: seiko starts its flexible state at the command in force (δ = θ − q^d_j, within
        its limits); open_loop and admittance blend the step between the command in force and their
        own output away over ``TRANSFER_TIME`` (:meth:`_transfer`)."""
        rt, robot = self.retargeter, self.robot
        q_d = rt.state.q
        self._transfer_from = None
        if self.mode == "seiko":
            max_offset = robot.control.max_command_offset
            offset = np.clip(self.command - q_d[7:], -max_offset, max_offset)
            offset = np.clip(offset, robot.position_lower - q_d[7:], robot.position_upper - q_d[7:])
            self.torque_limits.reset()
            self.controller.reset(q_d, rt.desired_wrenches(), rt.switcher.active_mask(), self._rotations(), offset)
        elif self.mode in ("open_loop", "admittance"):
            if self.mode == "admittance":
                self.baseline.reset(q_d)
            self._transfer_from = self.command.copy()     # the step to blend away at the first tick
            self._transfer_ratio = 0.0

    def _rotations(self) -> dict[str, np.ndarray]:
        return {n: s.rotation for n, s in self.retargeter.contacts.items()}

    # --- one tick ---------------------------------------------------------------------------
    def tick(self, measurements: Measurements | None) -> tuple[np.ndarray, TickReport]:
        """One control period. ``measurements`` may be None in kinematic mode. Returns θcmd (n,).

        The three stages are also callable one by one (a runtime times them):
        :meth:`estimate`, :meth:`retarget`, :meth:`control`.
        """
        admittance = self.estimate(measurements)
        report = self.retarget(admittance)
        return self.control(report)

    def estimate(self, measurements: Measurements | None) -> dict[str, np.ndarray] | None:
        """Stage 1: sensor processing; returns the free-effector admittance twists (seiko mode)."""
        robot, rt = self.robot, self.retargeter
        seiko = self.mode == "seiko"
        self._closed = (seiko or self.mode == "admittance") and measurements is not None
        self._sensor_error = None
        if measurements is None:
            return None
        try:
            check_measurements(measurements, robot)
        except SensorError as err:          # nothing is updated from this frame
            self.sensor_faults += 1
            self._sensor_error = str(err)
            return None
        if seiko:
            predicted = np.multiply(self.controller.wrench_rates, robot.dt, out=self._predicted)
        else:
            predicted = self._zero_wrench
        # measured wrenches are processed in every mode (they are recorded); only seiko blends them
        self.estimator.update(measurements, self._rotations(), predicted, rt.switcher.active_mask(), blend=seiko)
        self.torque_filter.update(measurements.joint_torques)
        return self._free_effector_admittance() if seiko else None

    def retarget(self, admittance: dict[str, np.ndarray] | None = None) -> StepReport:
        """Stage 2: SEIKO Retargeting (never raises; see :class:`Retargeter`)."""
        return self.retargeter.step(admittance)

    def control(self, report: StepReport) -> tuple[np.ndarray, TickReport]:
        """Stage 3: the selected controller turns the desired state into joint commands θcmd (n,)."""
        robot, rt = self.robot, self.retargeter
        ok, status, error = True, self.mode, None
        q_d = rt.state.q
        if self._sensor_error is not None and self._closed:
            self.controller_faults += 1         # hold self.command: this tick has no usable sensors
            return self.command, TickReport(report, False, "sensor_fault", self._sensor_error)
        if self.mode in ("kinematic", "open_loop") or not self._closed:
            self.command = q_d[7:].copy()
        elif self.mode == "seiko":
            try:
                self.command = self._seiko_step(q_d)
                status = "solved"
            except SolverError as err:
                self.controller_faults += 1
                ok, status, error = False, "solver_failure", str(err)   # hold self.command
        else:
            poses = {n: rt.effector_pose(n) for n in robot.effectors}
            in_contact = {n: s.in_contact for n, s in rt.contacts.items()}
            self.command = self.baseline.step(q_d, poses, rt.desired_wrenches(), self.estimator.filtered,
                                              in_contact, self._rotations())
        if self._transfer_from is not None:
            self.command = self._transfer(self.command)
        return self.command, TickReport(report, ok, status, error)

    def _transfer(self, output: np.ndarray) -> np.ndarray:
        """After a switch to open_loop or admittance: ``output + (1 − r) (θ_switch − output_switch)``,
        r rising from 0 to 1 over ``TRANSFER_TIME`` — the step between the command in force at the
        switch and the new mode's first output fades out, then the new mode commands alone."""
        if self._transfer_ratio == 0.0:
            self._transfer_step = self._transfer_from - output
        self._transfer_ratio = min(1.0, self._transfer_ratio + self.robot.dt / TRANSFER_TIME)
        if self._transfer_ratio >= 1.0:
            self._transfer_from = None
            return output
        return output + (1.0 - self._transfer_ratio) * self._transfer_step

    def _seiko_step(self, q_d: np.ndarray) -> np.ndarray:
        rt, c = self.retargeter, self.robot.control
        ctrl, est = self.controller, self.estimator
        active = rt.switcher.active_mask()
        if active.tobytes() != ctrl.active.tobytes():    # the retargeting's contact set changed
            ctrl.set_contacts(active, self._rotations(), q_d)
        # (10) Δλ_effort/dt = λ̇^d + Kp (λ^d − λ̃_read) − Kd λ̇_read
        lam_d = rt.desired_wrenches()                        # λ^d (m,), overrides applied
        target = rt.desired_wrench_rates()
        lam_d -= est.filtered
        lam_d *= c.gain_p
        target += lam_d
        target -= c.gain_d * est.rate
        if self.torque_limits_enabled:
            bound = self.torque_limits.update(self.torque_filter.value, ctrl.torques)
        else:
            bound = self._no_torque_bound
        free = {n: rt.effector_pose(n) for n, s in rt.contacts.items() if not s.in_contact}
        return ctrl.step(q_d, target, free, bound)

    def _free_effector_admittance(self) -> dict[str, np.ndarray]:
        """Eq. (14) twists for free effectors from their measured wrenches (world frame)."""
        out = {}
        kin = self.estimator.kinematics
        read = self.estimator.read
        for name, s in self.retargeter.contacts.items():
            if s.in_contact:
                continue
            e = self.robot.effectors[name]
            kc = self.robot.control.for_kind(e.kind)
            w = read[self.slices[name]]
            if e.kind == "plane":
                R = kin.rotation(name)
                out[name] = free_effector_twist(kc, R @ w[:3], R @ w[3:])
            else:   # point wrenches are stored in the contact frame: back to world
                out[name] = free_effector_twist(kc, s.rotation @ w)
        return out
