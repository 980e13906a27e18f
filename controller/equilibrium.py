"""Quasi-static equilibrium ``g(q) = S τ + Σ J_kᵀ λ_k`` and its linearisation (paper eqs. 1–2, 21).

:class:`EquilibriumModel` evaluates, at a posture ``q`` and stacked contact wrenches ``λ`` (all
effectors, config order; see ``Robot.wrench_slices``):

- ``residual``  ``F(q, λ) = g(q) − Σ J_kᵀ λ_k`` (nv). Its joint rows are the joint torques that hold the
  posture; its 6 base rows must vanish in equilibrium.
- ``d_residual_dq`` ``∂F/∂q`` (nv × nv), analytical (Pinocchio static-torque derivatives), with
  plane wrenches fixed in their (moving) contact frame and point forces fixed in the world-fixed
  contact frame.
- ``d_residual_dlambda`` ``∂F/∂λ = −[J_kᵀ …]`` (nv × m).

Plane wrenches pair with the LOCAL Jacobian of the contact frame; point forces ``C_k f`` (world)
pair with the linear rows of the LOCAL_WORLD_ALIGNED Jacobian. Pinocchio's tangent space is used
throughout (base twist in the base frame).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from seiko_teleop.controller.robot import Robot

LOCAL = pin.ReferenceFrame.LOCAL
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class EquilibriumModel:
    """Evaluates the equilibrium residual, its derivatives and the effector kinematics at one posture.

    Call :meth:`update` once per tick; the results are attributes (preallocated arrays, overwritten).
    """

    def __init__(self, robot: Robot):
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        nv, m = robot.nv, robot.wrench_size
        self.slices = robot.wrench_slices()
        self.effectors = list(robot.effectors.values())
        self.frame_ids = [robot.frame_ids[e.name] for e in self.effectors]
        self.frames = [self.model.frames[f] for f in self.frame_ids]
        self.residual = np.zeros(nv)
        self.d_residual_dq = np.zeros((nv, nv))
        #: ∂F/∂λ (nv, m): a transposed view of a row-major (m, nv) buffer written one effector at a time
        self._dF_dlambda_T = np.zeros((m, nv))
        self.d_residual_dlambda = self._dF_dlambda_T.T
        self.gravity = np.zeros(nv)
        #: per effector: world placement and LWA Jacobian (6×nv, [linear; angular]).
        #: The placements are references into ``data`` (overwritten by each update; copy to keep one).
        self.placements: dict[str, pin.SE3] = {e.name: self.data.oMf[f] for e, f in zip(self.effectors, self.frame_ids)}
        self.jacobians_world: dict[str, np.ndarray] = {}
        # External forces on the joints (parent-joint frames), passed to Pinocchio as one persistent
        # StdVec_Force (a Python list is converted on every call). Only the effectors' parent joints
        # are ever non-zero; they are written through writable views ``[f; τ]`` of their entries.
        self._fext = pin.StdVec_Force()
        for _ in range(self.model.njoints):
            self._fext.append(pin.Force.Zero())
        joint_force = {j: self._fext[j].vector for j in {frame.parentJoint for frame in self.frames}}
        # per effector, in config order: (name, frame id, is a plane, wrench slice, jXf* (6×6) that moves
        # a frame wrench [f; τ] to its parent joint, the parent joint's force view, world placement)
        self._layout = [(e.name, fid, e.kind == "plane", self.slices[e.name], frame.placement.toDualActionMatrix(),
                         joint_force[frame.parentJoint], self.placements[e.name])
                        for e, fid, frame in zip(self.effectors, self.frame_ids, self.frames)]
        self._joint_forces = list(joint_force.values())
        self._rot_term = np.zeros((nv, nv))
        self._skew = np.zeros((3, 3))
        n_point = sum(e.kind != "plane" for e in self.effectors)
        self._rot_forces: list = [None] * n_point        # world forces φ of the active point contacts
        self._rot_jacobians: list = [None] * n_point     # and their LWA Jacobians

    def update(self, q: np.ndarray, wrenches: np.ndarray, contact_rotations: dict[str, np.ndarray],
               active: np.ndarray | None = None, derivatives: bool = True) -> None:
        """Evaluate everything at ``q`` with stacked wrenches ``wrenches`` (m,).

        ``contact_rotations[name]`` is the world rotation ``C_k`` of a point contact frame.
        ``active`` (bool per effector) selects the contacts whose wrench enters ``F``; the others
        are treated as zero. Jacobians are computed for every effector.
        """
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        for f in self._joint_forces:
            f.fill(0.0)
        dF_dlam_T = self._dF_dlambda_T                                         # (m, nv) = ∂F/∂λᵀ
        jacobians, n_rot = self.jacobians_world, 0
        for i, (name, fid, plane, sl, X, joint_force, placement) in enumerate(self._layout):
            J_world = jacobians[name] = pin.getFrameJacobian(model, data, fid, LWA)
            on = active is None or active[i]
            if plane:
                np.negative(pin.getFrameJacobian(model, data, fid, LOCAL), out=dF_dlam_T[sl])   # −J_local
                if on:
                    joint_force += X @ wrenches[sl]                           # wrench [f; τ] in the frame
                continue
            C_T = contact_rotations[name].T
            np.matmul(C_T, J_world[:3], out=dF_dlam_T[sl])
            np.negative(dF_dlam_T[sl], out=dF_dlam_T[sl])                     # −Cᵀ J_lin
            if on:
                phi = wrenches[sl] @ C_T                                      # world force C λ
                if phi.any():
                    joint_force += X[:, :3] @ (phi @ placement.rotation)      # force [Rᵀφ; 0] in the frame
                    self._rot_forces[n_rot] = phi
                    self._rot_jacobians[n_rot] = J_world
                    n_rot += 1
        if derivatives:
            dF_dq = self.d_residual_dq
            dF_dq[:] = pin.computeStaticTorqueDerivatives(model, data, q, self._fext)
            self.residual[:] = data.tau       # the derivative pass also evaluates g − Σ Jᵀf
            # point forces are fixed in the world, not in the moving frame: ∂(R)/∂q adds −J_linᵀ [φ]× J_ang
            for phi, J_world in zip(self._rot_forces[:n_rot], self._rot_jacobians[:n_rot]):
                S = self._skew
                S[0, 1], S[0, 2], S[1, 2] = -phi[2], phi[1], -phi[0]
                S[1, 0], S[2, 0], S[2, 1] = phi[2], -phi[1], phi[0]
                np.matmul(J_world[:3].T, S @ J_world[3:], out=self._rot_term)
                dF_dq -= self._rot_term
        else:
            self.residual[:] = pin.computeStaticTorque(model, data, q, self._fext)

    def placement(self, name: str) -> pin.SE3:
        return self.placements[name]


def static_residual(robot: Robot, q: np.ndarray, wrenches: np.ndarray,
                    contact_rotations: dict[str, np.ndarray], active: np.ndarray | None = None) -> np.ndarray:
    """``g(q) − Σ J_kᵀ λ_k`` computed independently with RNEA at zero velocity and acceleration.

    External forces are passed to RNEA as spatial forces on the parent joints; used to check the
    retargeting's state against the full nonlinear equilibrium.
    """
    model = robot.model
    data = model.createData()
    pin.forwardKinematics(model, data, q)       # joint placements; only the effector frames are placed below
    zero_force = pin.Force.Zero()
    fext = [zero_force] * model.njoints         # one shared zero (RNEA copies the values); entries that
    slices = robot.wrench_slices()              # receive a force are replaced, never added to in place
    for i, e in enumerate(robot.effectors.values()):
        if active is not None and not active[i]:
            continue
        fid = robot.frame_ids[e.name]
        frame = model.frames[fid]
        w = wrenches[slices[e.name]]
        if e.kind == "plane":
            f_local = pin.Force(w[:3], w[3:])
        else:
            pin.updateFramePlacement(model, data, fid)
            f_local = pin.Force(data.oMf[fid].rotation.T @ (contact_rotations[e.name] @ w), np.zeros(3))
        fext[frame.parentJoint] = fext[frame.parentJoint] + frame.placement.act(f_local)
    zero = np.zeros(model.nv)
    return pin.rnea(model, data, q, zero, zero, fext)
