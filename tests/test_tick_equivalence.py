"""The per-tick shortcuts (issue 18: cheaper tick, same results) against the plain expressions they replace.

Each shortcut must give the reference's numbers bit for bit (``assert_array_equal``, no tolerance):

- ``Retargeter.effector_pose`` places only the requested frame after ``forwardKinematics``: equal to
  ``framesForwardKinematics`` on a fresh ``Data`` at the retargeted posture.
- ``static_residual`` (the RNEA check of every kinematic tick) uses one shared zero force and places
  only the point-contact frames: equal to RNEA with a list of ``Force.Zero()`` per joint and every
  frame placed (the previous expression, kept below as the reference).

Whole runs were compared by a script against main (wall_push and contact_switch with the SEIKO
Controller, hand_push kinematic, 2–2.5 s each: desired and measured wrench logs, q^d, τ^d, base
height): each branch run bit-identical to one of main's own run-to-run variants (docs/benchmarks.md).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

import controller
from controller.equilibrium import static_residual


def reference_static_residual(robot, q, wrenches, contact_rotations, active=None):
    """``g(q) − Σ J_kᵀ λ_k`` (N, N·m) as static_residual computed it before the shortcut."""
    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    fext = [pin.Force.Zero() for _ in range(model.njoints)]
    slices = robot.wrench_slices()
    for i, e in enumerate(robot.effectors.values()):
        if active is not None and not active[i]:
            continue
        fid = robot.frame_ids[e.name]
        frame = model.frames[fid]
        w = wrenches[slices[e.name]]
        if e.kind == "plane":
            f_local = pin.Force(w[:3], w[3:])
        else:
            f_local = pin.Force(data.oMf[fid].rotation.T @ (contact_rotations[e.name] @ w), np.zeros(3))
        fext[frame.parentJoint] += frame.placement.act(f_local)
    zero = np.zeros(model.nv)
    return pin.rnea(model, data, q, zero, zero, fext)


def test_effector_pose_equals_all_frames_placed(robot):
    """m and rad: every effector's retargeted pose, asked in any order and again, equals the full pass."""
    rt = controller.Retargeter(robot)
    rng = np.random.default_rng(5)
    names = list(robot.effectors)
    for _ in range(5):
        rt.state.q = pin.randomConfiguration(robot.model, -np.ones(robot.nq), np.ones(robot.nq))
        rt._tick += 1                                # a new tick: the cached placements are stale
        data = robot.model.createData()
        pin.framesForwardKinematics(robot.model, data, rt.state.q)
        for name in list(rng.permutation(names)) + names:
            ref = data.oMf[robot.frame_ids[name]]
            got = rt.effector_pose(name)
            np.testing.assert_array_equal(got.translation, ref.translation)
            np.testing.assert_array_equal(got.rotation, ref.rotation)


def test_static_residual_equals_the_previous_expression(robot):
    """N and N·m: random postures, wrenches (±300 N), contact rotations and active sets, bit for bit."""
    rng = np.random.default_rng(11)
    model = robot.model
    for k in range(40):
        q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
        w = rng.normal(scale=300.0, size=robot.wrench_size)
        rotations = {n: pin.Quaternion(*rng.normal(size=4)).normalized().matrix() for n in robot.effectors}
        active = None if k % 3 == 0 else rng.random(len(robot.effectors)) < 0.7
        np.testing.assert_array_equal(static_residual(robot, q, w, rotations, active),
                                      reference_static_residual(robot, q, w, rotations, active))
