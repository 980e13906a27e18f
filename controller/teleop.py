"""The operator-facing retargeting stage: commands in, a feasible desired state out, every tick.

:class:`Retargeter` ties together command processing (:mod:`controller.commands`), contact
switching (:mod:`controller.switching`) and the QP (:mod:`controller.retargeting`). Its command
methods validate their input and raise :class:`~controller.errors.CommandError` naming the field,
leaving the state untouched; :meth:`Retargeter.step` never raises: on a solver failure it keeps
the last valid desired state, reports the fault in :class:`StepReport` and goes on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from seiko_teleop.controller.commands import Goal, PoseCommandFilter
from seiko_teleop.controller.errors import CommandError, SolverError, check_finite
from seiko_teleop.controller.geometry import frame_from_normal, quat_xyzw_to_matrix
from seiko_teleop.controller.retargeting import RetargetingQP, RetargetingState, StaticInverseDynamics
from seiko_teleop.controller.robot import Robot
from seiko_teleop.controller.switching import ContactSwitcher, Phase

#: consecutive failed ticks (100 ms at 500 Hz) after which the unloadings in progress are cancelled:
#: a held state repeats the same problem, so an unloading the QP cannot continue would freeze the
#: retargeting for good
ABORT_UNLOADING_AFTER_FAILED_TICKS = 50


@dataclass
class StepReport:
    """What one retargeting tick did."""

    ok: bool
    status: str
    iterations: int
    removed: list[str] = field(default_factory=list)
    error: str | None = None
    #: contacts whose unloading this tick cancelled after repeated failures (they stay enabled)
    aborted: list[str] = field(default_factory=list)


class Retargeter:
    """SEIKO Retargeting with its command processing and contact switching."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.dt = robot.dt
        self.qp = RetargetingQP(robot)
        self.static_id = StaticInverseDynamics(robot)
        self.switcher = ContactSwitcher(robot)
        self.filters = {name: PoseCommandFilter(robot.commands, robot.dt) for name in robot.effectors}
        self.slices = robot.wrench_slices()
        self.time = 0.0
        self.faults = 0
        self.failed_ticks = 0        # consecutive failed ticks (0 after a solved one)
        self.aborted_unloadings = 0  # unloadings cancelled after ABORT_UNLOADING_AFTER_FAILED_TICKS failures
        self.overrides: dict[str, np.ndarray] = {}
        self._kin_data = robot.model.createData()
        self._tick, self._kin_tick = 0, -1
        self._kin_fresh: set[int] = set()   # frames of _kin_data placed at this tick's q
        self.reset(robot.q_default, [e.name for e in robot.effectors.values() if e.support])

    # --- state ------------------------------------------------------------------------------
    def reset(self, q: np.ndarray, contacts: list[str], normals: dict[str, np.ndarray] | None = None) -> None:
        """Start from posture ``q`` (nq,) with ``contacts`` enabled; wrenches from static ID."""
        robot = self.robot
        q = np.array(q, float)
        if q.shape != (robot.nq,) or not np.all(np.isfinite(q)):
            raise CommandError("initial.q", f"expected {robot.nq} finite numbers")
        norm = float(np.linalg.norm(q[3:7]))
        if norm < 1e-6:
            raise CommandError("initial.q", "the base quaternion q[3:7] has zero length")
        q[3:7] /= norm
        for name, normal in (normals or {}).items():
            if name in contacts:
                n = check_finite(f"initial.normals.{name}", normal, 3)
                if np.linalg.norm(n) < 1e-6:
                    raise CommandError(f"initial.normals.{name}", "a normal of zero length")
        self.state = RetargetingState(q, np.zeros(robot.wrench_size), np.zeros(robot.n),
                                      np.zeros(robot.nv), np.zeros(robot.wrench_size))
        self._tick += 1
        poses = {n: self.effector_pose(n).copy() for n in robot.effectors}
        rotations = {}
        for name in contacts:
            e = robot.effector(name)
            if e.kind == "point":
                normal = (normals or {}).get(name)
                rotations[name] = frame_from_normal(normal) if normal is not None \
                    else frame_from_normal(-poses[name].rotation[:, 2])
        self.switcher.reset(contacts, rotations)
        lam, tau = self.static_id.solve(q, self.switcher.states)
        self.state.wrenches[:], self.state.torques[:] = lam, tau
        self.q_ref = q.copy()
        self.frozen = {n: poses[n] for n in contacts}
        self.targets = dict(poses)
        self._target_arrays: dict[str, tuple] = {}     # the filter outputs each target was made from
        for name, f in self.filters.items():
            f.reset(poses[name].translation, poses[name].rotation)
        self.ramp = 0.0 if robot.startup_ramp > 0 else 1.0
        self.overrides.clear()
        self.qp.initialised = False
        self.failed_ticks = 0
        self.last_report = StepReport(True, "reset", 0)

    @property
    def contacts(self):
        return self.switcher.states

    def wrench(self, name: str) -> np.ndarray:
        """Current desired wrench of ``name`` in its contact frame (retargeting state, no override)."""
        return self.state.wrenches[self.slices[name]]

    def desired_wrench(self, name: str) -> np.ndarray:
        """Desired wrench handed downstream: the override when one is set, else the state."""
        return self.desired_wrenches()[self.slices[name]] if name in self.overrides else self.wrench(name)

    def desired_wrench_rate(self, name: str) -> np.ndarray:
        """Rate (N/s, N·m/s) of :meth:`desired_wrench`: an overridden force is constant."""
        if name in self.overrides:
            return self.desired_wrench_rates()[self.slices[name]]
        return self.state.wrench_rates[self.slices[name]]

    def desired_wrenches(self) -> np.ndarray:
        """Every effector's desired wrench (overrides applied), stacked in config order (m,; a new array)."""
        return self._with_overrides(self.state.wrenches, None)

    def desired_wrench_rates(self) -> np.ndarray:
        """Every effector's desired wrench rate (an overridden force is constant), stacked (m,; new)."""
        return self._with_overrides(self.state.wrench_rates, 0.0)

    def _with_overrides(self, stacked: np.ndarray, value: float | None) -> np.ndarray:
        """A copy of ``stacked`` (m,) whose overridden force components are the override (``value``
        None) or ``value``."""
        out = stacked.copy()
        for name, force in self.overrides.items():
            start = self.slices[name].start
            out[start:start + force.size] = force if value is None else value
        return out

    def effector_pose(self, name: str) -> pin.SE3:
        """Retargeted (desired) world pose of an effector at the current state ``q^d``."""
        # joint placements once per tick, then only the requested effector frames (the same product
        # oMi[parent]·placement as framesForwardKinematics, without its pass over every frame)
        if self._kin_tick != self._tick:
            pin.forwardKinematics(self.robot.model, self._kin_data, self.state.q)
            self._kin_tick = self._tick
            self._kin_fresh.clear()
        fid = self.robot.frame_ids[name]
        if fid not in self._kin_fresh:
            pin.updateFramePlacement(self.robot.model, self._kin_data, fid)
            self._kin_fresh.add(fid)
        return self._kin_data.oMf[fid]

    def target_pose(self, name: str) -> pin.SE3:
        """The target the retargeting pursues: the processed command, or the frozen contact pose."""
        return self.frozen[name] if self.contacts[name].in_contact else self.targets[name]

    # --- commands (validated; raise CommandError, state unchanged) ---------------------------
    def _effector(self, name, field: str):
        if not isinstance(name, str) or name not in self.robot.effectors:
            raise CommandError(field, f"unknown effector {name!r}; known: {', '.join(self.robot.effectors)}")
        return self.robot.effectors[name]

    def move(self, effector: str, position=None, delta=None, orientation=None, speed: float = 0.05,
             angular_speed: float = 0.3) -> None:
        """Move a free effector's goal: absolute world ``position`` (m) or ``delta`` from its current
        goal, optional ``orientation`` quaternion [x y z w]; reached at ``speed`` m/s."""
        self._effector(effector, "move.effector")
        if self.contacts[effector].in_contact:
            raise CommandError("move.effector", f"{effector} is in contact; disable it before moving it")
        if (position is None) == (delta is None) and orientation is None:
            raise CommandError("move", "give exactly one of position or delta (or an orientation)")
        if position is not None and delta is not None:
            raise CommandError("move", "give position or delta, not both")
        vmax = self.robot.commands.max_velocity
        speed = float(check_finite("move.speed", speed))
        if not 0.0 < speed <= vmax[0]:
            raise CommandError("move.speed", f"must be in (0, {vmax[0]}] m/s, got {speed}")
        angular_speed = float(check_finite("move.angular_speed", angular_speed))
        if not 0.0 < angular_speed <= vmax[1]:
            raise CommandError("move.angular_speed", f"must be in (0, {vmax[1]}] rad/s, got {angular_speed}")
        f = self.filters[effector]
        goal_p = f.goal.position if f.goal is not None else None
        goal_R = f.goal.rotation if f.goal is not None else None
        if position is not None:
            goal_p = check_finite("move.position", position, 3)
        if delta is not None:
            goal_p = f.goal_position() + check_finite("move.delta", delta, 3)
        if orientation is not None:
            quat = check_finite("move.orientation", orientation, 4)
            if np.linalg.norm(quat) < 1e-6:
                raise CommandError("move.orientation", "a quaternion of zero norm")
            goal_R = quat_xyzw_to_matrix(quat)
        f.set_goal(Goal(goal_p, goal_R, speed, angular_speed))

    def set_target(self, effector: str, pose: pin.SE3) -> None:
        """Put a free effector's target on ``pose`` (world ``pin.SE3``) now, without the eq.-8 speed
        profile of :meth:`move` (for a caller that plans its own trajectory, one pose per tick). The
        anti-windup clamp still holds: the target stays within ``commands.clamp_radius`` (m, rad)
        of the retargeted pose, so a far pose is approached, not jumped to."""
        self._effector(effector, "set_target.effector")
        if self.contacts[effector].in_contact:
            raise CommandError("set_target.effector", f"{effector} is in contact; disable it before moving it")
        if not isinstance(pose, pin.SE3):
            raise CommandError("set_target.pose", f"a pinocchio.SE3 is required, got {type(pose).__name__}")
        p = check_finite("set_target.pose.translation", pose.translation, 3)
        R = check_finite("set_target.pose.rotation", pose.rotation.reshape(-1), 9).reshape(3, 3)
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise CommandError("set_target.pose.rotation", "not a rotation matrix (orthonormal, det +1)")
        self.filters[effector].reset(p, R)
        self.targets[effector] = pin.SE3(R.copy(), p.copy())
        self._target_arrays.pop(effector, None)

    def set_velocity(self, effector: str, linear, angular=(0.0, 0.0, 0.0)) -> None:
        """Stream a world twist (m/s, rad/s) for a free effector; it expires unless renewed."""
        self._effector(effector, "velocity.effector")
        lin = check_finite("velocity.linear", linear, 3)
        ang = check_finite("velocity.angular", angular, 3)
        vmax = self.robot.commands.max_velocity
        if np.linalg.norm(lin) > vmax[0] + 1e-12:
            raise CommandError("velocity.linear", f"norm above {vmax[0]} m/s")
        if np.linalg.norm(ang) > vmax[1] + 1e-12:
            raise CommandError("velocity.angular", f"norm above {vmax[1]} rad/s")
        f = self.filters[effector]
        f.goal = None
        f.set_velocity(np.concatenate([lin, ang]), self.time)

    def set_contact(self, effector: str, enabled: bool, normal=None) -> bool:
        """Enable (freeze the pose, ramp the load up) or disable (ramp down, then free) a contact.

        ``normal`` (world, unit-normalised here) is the surface normal of a point contact, pointing
        toward the robot; by default the reverse of the hand frame's z axis. Enabling a contact
        that is still unloading cancels the unloading: it keeps its frozen pose and frame (``normal``
        is then ignored) and its load ramps up again. Returns False when nothing changes.
        """
        e = self._effector(effector, "contact.effector")
        if not isinstance(enabled, (bool, np.bool_)):
            raise CommandError("contact.enabled", f"must be true or false, got {enabled!r}")
        if not enabled:
            changed = self.switcher.request_disable(effector)
            self.overrides.pop(effector, None)
            return changed
        pose = self.effector_pose(effector)
        if e.kind == "point":
            if normal is not None:
                n = check_finite("contact.normal", normal, 3)
                if np.linalg.norm(n) < 1e-6:
                    raise CommandError("contact.normal", "a normal of zero length")
                rotation = frame_from_normal(n)
            else:
                rotation = frame_from_normal(-pose.rotation[:, 2])
        else:
            if normal is not None:
                raise CommandError("contact.normal", f"{effector} is a plane contact: its normal is its frame z")
            rotation = np.eye(3)
        was_in_contact = self.contacts[effector].in_contact
        changed = self.switcher.request_enable(effector, rotation)
        if changed and not was_in_contact:
            self.frozen[effector] = pose.copy()
        return changed

    def push(self, effector: str, normal_force: float | None) -> None:
        """Pushing mode: drive an enabled contact's normal force to ``normal_force`` (N); None stops."""
        self._effector(effector, "push.effector")
        if normal_force is not None:
            normal_force = float(check_finite("push.normal_force", normal_force))
        self.switcher.request_push(effector, normal_force, self.wrench(effector))

    def override_force(self, forces: dict[str, object]) -> None:
        """Replace the desired forces handed downstream (contact frame, N) without touching the
        retargeting's own state; an empty dict clears every override."""
        parsed = {}
        for name, value in forces.items():
            self._effector(name, "override_force")
            if not self.contacts[name].in_contact:
                raise CommandError(f"override_force.{name}", f"{name} is not in contact")
            parsed[name] = check_finite(f"override_force.{name}", value, 3)
        if not forces:
            self.overrides.clear()
        self.overrides.update(parsed)

    # --- tick -------------------------------------------------------------------------------
    def step(self, admittance: dict[str, np.ndarray] | None = None) -> StepReport:
        """One retargeting tick (dt). ``admittance[name]`` is a world twist added for free effectors."""
        robot, dt, st = self.robot, self.dt, self.state
        saved = {n: c.snapshot() for n, c in self.contacts.items()}
        wrenches_before = st.wrenches.copy()
        removed = self.switcher.update({n: self.wrench(n) for n in robot.effectors},
                                       robot.commands.push_force_rate, robot.commands.push_force_clamp)
        for name in removed:
            st.wrenches[self.slices[name]] = 0.0
        self.qp.eq.update(st.q, st.wrenches, {n: s.rotation for n, s in self.contacts.items()},
                          self.switcher.active_mask())
        for name, f in self.filters.items():
            if self.contacts[name].in_contact:
                f.hold(self.frozen[name])
                continue
            pose = self.qp.eq.placements[name]
            extra = None if admittance is None else admittance.get(name)
            p, R = f.update(self.time, pose.translation, pose.rotation, extra)
            made_from = self._target_arrays.get(name)
            if made_from is None or p is not made_from[0] or R is not made_from[1]:
                self.targets[name] = pin.SE3(R, p)   # the filter returns its same arrays while it holds
                self._target_arrays[name] = (p, R)
        try:
            self.qp.build(st, self.contacts, self.frozen, self.targets, self.q_ref, kinematics_done=True)
            x = self.qp.solve()
        except SolverError as err:
            # a failed tick changes nothing: undo this tick's switching bookkeeping too
            for name, snap in saved.items():
                self.contacts[name].restore(snap)
            st.wrenches[:] = wrenches_before
            self.faults += 1
            self.qp.initialised = False        # cold start next tick
            st.velocity[:] = 0.0
            st.wrench_rates[:] = 0.0
            self.time += dt
            self.failed_ticks += 1
            aborted = []
            if self.failed_ticks >= ABORT_UNLOADING_AFTER_FAILED_TICKS:
                aborted = [n for n in self.switcher.unloading() if self.switcher.cancel_disable(n)]
                self.aborted_unloadings += len(aborted)
                if aborted:
                    err = SolverError(f"{err}; unloading of {', '.join(aborted)} cancelled after "
                                      f"{self.failed_ticks} failed ticks (the contact stays enabled)")
            self.last_report = StepReport(False, "solver_failure", self.qp.last_iterations, [], str(err), aborted)
            return self.last_report
        self.failed_ticks = 0
        self.ramp = min(1.0, self.ramp + dt / robot.startup_ramp) if robot.startup_ramp > 0 else 1.0
        x *= self.ramp
        nv = robot.nv
        v, lam_dot = x[:nv], x[nv:]
        for name, s in self.contacts.items():
            if not s.in_contact:
                lam_dot[self.slices[name]] = 0.0
        st.torques[:] = self.qp.predicted_torques(x)
        st.velocity[:] = v
        st.wrench_rates[:] = lam_dot
        st.q = pin.integrate(robot.model, st.q, v * dt)
        st.q[7:] = np.minimum(np.maximum(st.q[7:], robot.position_lower), robot.position_upper)   # clip
        st.wrenches += dt * lam_dot
        self.time += dt
        self._tick += 1
        for name in removed:       # the removed effector is free again: its command starts where it is
            self.overrides.pop(name, None)
            pose = self.effector_pose(name)
            self.filters[name].reset(pose.translation, pose.rotation)
        status = "solved_relaxed_rates" if self.qp.relaxed else "solved"
        self.last_report = StepReport(True, status, self.qp.last_iterations, removed)
        return self.last_report

    def phase(self, name: str) -> Phase:
        return self.contacts[name].phase
