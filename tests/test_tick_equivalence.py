"""The per-tick shortcuts (issue 18: cheaper tick, same results) against the plain expressions they replace.

Each shortcut must give the reference's numbers bit for bit (``assert_array_equal``, no tolerance):

- ``Retargeter.effector_pose`` places only the requested frame after ``forwardKinematics``: equal to
  ``framesForwardKinematics`` on a fresh ``Data`` at the retargeted posture.
- ``static_residual`` (the RNEA check of every kinematic tick) uses one shared zero force and places
  only the point-contact frames: equal to RNEA with a list of ``Force.Zero()`` per joint and every
  frame placed (the previous expression, kept below as the reference).

The compiled kernels (``controller/kernels.py``, numba) sum in another order than NumPy/BLAS, so they
are checked to ``RTOL`` = 1e-12 relative: ``|kernel − reference| ≤ RTOL · max|reference|`` per array,
infinite entries equal, on the inputs of a few hundred recorded ticks (a moving free hand, a point
contact enabled, pushed and disabled, with its unloading and removal):

- ``retargeting_qp_data`` against ``RetargetingQP.build``'s NumPy body (``reference_build`` below);
- ``log3`` / ``clamp_norm3`` against ``pin.log3`` / ``geometry.clamp_norm`` (within 10⁻² rad of π, where
  the logarithm is ill-conditioned: to 1e-12/√(π − θ), and no worse than Pinocchio as a rotation).

Whole runs were compared by a script against main (wall_push and contact_switch with the SEIKO
Controller, hand_push kinematic, 2–2.5 s each: desired and measured wrench logs, q^d, τ^d, base
height): each branch run bit-identical to one of main's own run-to-run variants (docs/benchmarks.md).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from seiko_teleop import controller
from seiko_teleop.controller.equilibrium import static_residual
from seiko_teleop.controller.geometry import clamp_norm, rotation_error

RTOL = 1e-12


def assert_close(got, ref, what="", floor=0.0):
    """``|got − ref| ≤ RTOL · max(max|ref|, floor)`` (finite entries; infinite ones equal). ``floor``:
    the scale of the terms an entry is a difference of, where that difference may vanish (a pose
    error is a difference of unit-size rotation entries and positions: ``floor = 1/dt``)."""
    got, ref = np.asarray(got, float), np.asarray(ref, float)
    assert got.shape == ref.shape, what
    inf = ~np.isfinite(ref)
    np.testing.assert_array_equal(got[inf], ref[inf], err_msg=what)
    fin = ~inf
    if fin.any():
        scale = max(float(np.abs(ref[fin]).max()), floor, 1e-300)
        err = float(np.abs(got[fin] - ref[fin]).max())
        assert err <= RTOL * scale, f"{what}: max |diff| {err:.3e} > {RTOL:g} × {scale:.3e}"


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


def reference_build(qp, eq, state, contacts, frozen, targets, q_ref):
    """``RetargetingQP.build`` as it was in NumPy (before issue 18's kernel), on ``qp``'s buffers,
    with the equilibrium model ``eq`` already evaluated at ``state.q`` (the expression the kernel replaces)."""
    robot, dt, nv, n = qp.robot, qp.dt, qp.robot.nv, qp.robot.n
    in_contact = tuple([contacts[e.name].in_contact for e in qp.effectors])
    if in_contact != qp._structure:
        qp._set_structure(in_contact)
    F = eq.residual
    A_full = qp.A_full                                           # (nv, nx)
    A_full[:, :nv] = eq.d_residual_dq
    A_full[:, nv:] = eq.d_residual_dlambda
    A_j, F_j = A_full[6:], F[6:]
    A, b, C, l, u = qp.A, qp.b, qp.C, qp.l, qp.u
    rows, c = qp._rows, qp._cost_c
    A[:6] = A_full[:6]
    b[:6] = -F[:6]
    C[:n] = A_j
    l[:n] = (qp._neg_torque_limit - F_j) / dt
    u[:n] = (robot.torque_limit - F_j) / dt
    c[:n] = F_j
    r = nv
    for (e, sl, _, rs), contact in zip(qp._layout, in_contact):
        J = eq.jacobians_world[e.name]
        placement = eq.placements[e.name]
        row = 6 + sl.start
        if contact:
            s = contacts[e.name]
            target = frozen[e.name]
            e_p = target.translation - placement.translation
            e_R = rotation_error(target.rotation, placement.rotation)
            if e.kind == "plane":
                A[row:row + 6, :nv] = J
                b[row:row + 3] = e_p
                b[row + 3:row + 6] = e_R
            else:
                A[row:row + 3, :nv] = J[:3]
                b[row:row + 3] = e_p
                rows[r:r + 3, :nv] = J[3:]
                c[r - 6:r - 3] = -clamp_norm(e_R, e.pose_clamp[1])
                r += 3
            qp._wrench_weight[sl] = s.wrench_weight()
            qp._wrench_target[sl] = s.wrench_target()
            qp._polytope_offset[rs.start - n] = -s.f_min
            qp._polytope_offset[rs.start - n + 1] = s.f_max
        else:
            target = targets[e.name]
            rows[r:r + 6, :nv] = J
            c[r - 6:r - 3] = -clamp_norm(target.translation - placement.translation, e.pose_clamp[0])
            c[r - 3:r] = -clamp_norm(rotation_error(target.rotation, placement.rotation), e.pose_clamp[1])
            r += 6
    b /= dt
    H, g = qp.H, qp.g
    np.copyto(H, qp.H0)
    g.fill(0.0)
    posture_err = np.minimum(np.maximum(q_ref[7:] - state.q[7:], -robot.posture_clamp), robot.posture_clamp)
    g[6:nv] = -robot.posture_weight * posture_err / dt
    M, c = rows[6:r], c[:r - 6]
    c /= dt
    WM = qp._cost_w[:r - 6, None] * M
    H += M.T @ WM
    g += WM.T @ c
    lam = state.wrenches
    H.flat[qp._wrench_diag] += qp._wrench_weight
    g[nv:] -= qp._wrench_weight * (qp._wrench_target - lam) / dt
    l[n:] = -(qp._polytope_all @ lam + qp._polytope_offset) / dt
    l[qp._free_rows] = -1.0
    qj = state.q[7:]
    qp.l_box[6:nv] = np.minimum(np.maximum(qp._neg_velocity_limit, (robot.position_lower - qj) / dt), 0.0)
    qp.u_box[6:nv] = np.maximum(np.minimum(robot.velocity_limit, (robot.position_upper - qj) / dt), 0.0)
    return r


def recorded_retargeting_ticks(robot, ticks=400):
    """A Retargeter driven through a moving free hand and a point contact enabled, pushed (30 N) and
    disabled; yields before each build's inputs are consumed (via a wrapped ``build``)."""
    rt = controller.Retargeter(robot)
    twin = controller.retargeting.RetargetingQP(robot)
    seen = []
    build = rt.qp.build

    def checked_build(state, contacts, frozen, targets, q_ref, kinematics_done=False):
        build(state, contacts, frozen, targets, q_ref, kinematics_done)
        r = reference_build(twin, rt.qp.eq, state, contacts, frozen, targets, q_ref)
        seen.append((r, tuple(s.phase for s in contacts.values())))
        for name in ("H", "g", "A", "b", "C", "l", "u", "l_box", "u_box"):
            assert_close(getattr(rt.qp, name), getattr(twin, name), f"tick {len(seen)} {name}",
                         floor=1.0 / robot.dt if name == "b" else 0.0)
        assert_close(rt.qp._rows[6:r], twin._rows[6:r], f"tick {len(seen)} stacked rows")

    rt.qp.build = checked_build
    rt.set_contact("left_hand", True, normal=[-1.0, 0.0, 0.0])
    rt.move("right_hand", delta=[0.15, -0.05, 0.1], orientation=[0.0, 0.2, 0.0, 0.98], speed=0.1)
    for k in range(ticks):
        if k == 120:
            rt.push("left_hand", 30.0)
        if k == 220:
            rt.set_contact("left_hand", False)
        rt.step()
    return seen


def test_retargeting_kernel_equals_the_numpy_build(robot):
    """H, g, A, b, C, l, u and the box bounds (QP units: 1/s², N/s, …) of 400 recorded ticks, 1e-12 relative."""
    seen = recorded_retargeting_ticks(robot)
    assert len(seen) == 400
    phases = {p for _, ph in seen for p in ph}
    assert {controller.switching.Phase.ENABLED, controller.switching.Phase.DISABLING} <= phases, phases
    assert len({r for r, _ in seen}) >= 2            # free and enabled point-contact row layouts both seen


def test_log3_and_clamp_norm_kernels(robot):
    """rad: random rotations, small angles (1e-9…1e-3 rad) and angles within 1e-2 of π; clamp_norm with
    in-radius, scaled, infinite and NaN vectors."""
    from seiko_teleop.controller.kernels import clamp_norm3, rotation_error3

    rng = np.random.default_rng(3)
    work, out = np.zeros((3, 3)), np.zeros(3)
    angles = np.concatenate([rng.uniform(0, np.pi, 200), 10.0 ** rng.uniform(-9, -3, 100),
                             np.pi - 10.0 ** rng.uniform(-8, -2, 100)])
    for theta in angles:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R = pin.Quaternion(*rng.normal(size=4)).normalized().matrix()
        R_target = pin.exp3(theta * axis) @ R
        rotation_error3(R_target, R, work, out)
        ref = rotation_error(R_target, R)
        err = np.abs(out - ref).max()
        if theta < np.pi - 1e-2:
            assert err <= 1e-12 * max(np.abs(ref).max(), 1e-300) + 1e-15, (theta, out, ref)
        else:
            # near π the logarithm is ill-conditioned (Pinocchio's branch there is accurate to the square
            # root of its nominal precision): the kernel's vector maps back onto R_target Rᵀ no worse than
            # Pinocchio's (within 1e-11), and the vectors agree to 1e-12 relative times 1/√(π − θ)
            D = R_target @ R.T
            assert np.abs(pin.exp3(out) - D).max() <= np.abs(pin.exp3(ref) - D).max() + 1e-11, theta
            assert err <= 1e-12 * np.abs(ref).max() / np.sqrt(np.pi - theta), (theta, out, ref)
    vectors = [rng.normal(size=3) * s for s in (1e-3, 0.1, 1.0, 10.0)] + [np.zeros(3), np.array([1e200, 0, 1e199]),
               np.array([np.inf, -1.0, -np.inf]), np.array([np.nan, 0.0, 1.0])]
    for v in vectors:
        for radius in (0.05, 0.5):
            clamp_norm3(v, radius, -1.0, out)
            np.testing.assert_allclose(out, -clamp_norm(v, radius), rtol=1e-15, atol=0.0)


def reference_controller_data(ctrl, q_desired, target_rates, free_targets, torque_bound):
    """``SeikoController.step``'s NumPy assembly of (11) before issue 18's kernel, into new arrays, from
    ``ctrl``'s state, its equilibrium model (evaluated at q̃) and its layout (the expression the kernel
    replaces). Returns the dict of QP data and the integration terms (M, r)."""
    robot, dt, nv, n = ctrl.robot, ctrl.dt, ctrl.nv, ctrl.n
    c = robot.control
    eq = ctrl.eq
    A, b = np.zeros_like(ctrl.A), np.zeros_like(ctrl.b)
    for i, e in enumerate(ctrl.effectors):      # the layout's rows: a free effector's λ̃̇ = 0
        sl = ctrl.slices[e.name]
        if not ctrl.active[i]:
            A[6 + sl.start:6 + sl.stop, nv + sl.start:nv + sl.stop] = np.eye(e.size)
    S, z = np.zeros_like(ctrl._S), np.zeros_like(ctrl._z)
    A_j = np.zeros_like(ctrl.A_j)
    theta = q_desired[7:] + ctrl.offset
    tau = ctrl.K * (theta - ctrl.q[7:])
    G = eq.residual
    G_j = G[6:] - tau
    A_j[:, :nv] = eq.d_residual_dq[6:]
    A_j[:, nv:] = eq.d_residual_dlambda[6:]
    A_j[np.arange(n), 6 + np.arange(n)] += ctrl.K
    M = np.multiply(ctrl._K_inv_col, A_j, out=S[:n])
    r = ctrl.K_inv * G_j / dt
    off = ctrl.offset + dt * r
    np.multiply(c.weight_command_rate, r, out=z[:n])
    z[:n] += (c.weight_command_offset * dt) * off
    for name, rows, plane, w_dt, p, R in ctrl._free_rows:
        target = free_targets[name]
        S[rows, :nv] = eq.jacobians_world[name][:rows.stop - rows.start]
        e = z[rows]
        np.subtract(target.translation, p, out=e[:3])
        if plane:
            e[3:] = rotation_error(target.rotation, R)
        e *= w_dt
    rows = ctrl._rows
    WS = ctrl._row_weights * S[:rows]
    H = S[:rows].T @ WS
    H[np.diag_indices(ctrl.nx)] += ctrl._H_diag0
    g = S[:rows].T @ z[:rows]
    g[nv:] -= ctrl.wrench_weight * target_rates
    A[:6, :nv] = eq.d_residual_dq[:6]
    A[:6, nv:] = eq.d_residual_dlambda[:6]
    np.negative(G[:6], out=b[:6])
    for name, sl, plane, p_frozen, R_frozen, p, R in ctrl._contacts_on:
        A[6 + sl.start:6 + sl.stop, :nv] = eq.jacobians_world[name][:sl.stop - sl.start]
        np.subtract(p_frozen, p, out=b[6 + sl.start:9 + sl.start])
        if plane:
            b[9 + sl.start:6 + sl.stop] = rotation_error(R_frozen, R)
    b /= dt
    C, l, u = np.zeros_like(ctrl.C), np.zeros_like(ctrl.l), np.zeros_like(ctrl.u)
    np.multiply(M, dt, out=C[:n])
    base = theta + dt * r
    l_c, u_c, l_t, u_t = l[:n], u[:n], l[n:], u[n:]
    np.maximum(np.subtract(robot.position_lower, base, out=l_c), ctrl._neg_offset_max - off, out=l_c)
    np.minimum(np.subtract(robot.position_upper, base, out=u_c), c.max_command_offset - off, out=u_c)
    np.minimum(l_c, u_c, out=l_c)
    np.multiply(A_j, dt, out=C[n:])
    C[n + np.arange(n), 6 + np.arange(n)] -= ctrl._dt_K
    np.negative(torque_bound, out=l_t)
    l_t -= tau
    l_t -= G_j
    np.subtract(torque_bound, tau, out=u_t)
    u_t -= G_j
    np.minimum(l_t, u_t, out=l_t)
    return {"H": H, "g": g, "A": A, "b": b, "C": C, "l": l, "u": u}, M, r


def test_controller_kernel_equals_the_numpy_assembly(robot):
    """The SEIKO Controller's H, g, A, b, C, l, u and its integration terms M (1), r (rad/s) on the
    recorded ticks of contact_switch in closed loop (MuJoCo; both feet and the right hand in contact,
    the left hand free with its retargeted target, the right foot unloading from 1.0 s), 1e-12 relative."""
    from seiko_teleop.server.runner import ScenarioRunner

    runner = ScenarioRunner("contact_switch", robot=robot, controller="seiko", meshes=False)
    ctrl = runner.pipeline.control.controller
    step, solve = ctrl.step, ctrl.dense.solve
    captured, checked = {}, []

    def recording_step(q_desired, target_rates, free_targets, torque_bound, integrate=True):
        captured.update(args=(q_desired.copy(), target_rates.copy(), dict(free_targets), torque_bound.copy()))
        return step(q_desired, target_rates, free_targets, torque_bound, integrate)

    def checked_solve(*a, **k):
        ref, M, r = reference_controller_data(ctrl, *captured["args"])
        for name, value in ref.items():
            assert_close(getattr(ctrl, name), value, f"tick {len(checked)} {name}",
                         floor=1.0 / robot.dt if name == "b" else 0.0)
        assert_close(ctrl._S[:robot.n], M, f"tick {len(checked)} M")
        assert_close(ctrl._r, r, f"tick {len(checked)} r")
        checked.append(tuple(ctrl.active))
        return solve(*a, **k)

    ctrl.step, ctrl.dense.solve = recording_step, checked_solve
    runner.run(duration=1.3)
    assert len(checked) >= 600
    assert any(not all(a) for a in checked)          # a free effector with a target was seen
