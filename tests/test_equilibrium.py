"""Quasi-static equilibrium F(q, λ) = g(q) − Σ J_kᵀ λ_k and its linearisation (paper eqs. 1–2, 21).

Derivatives are checked against central finite differences on the configuration manifold
(``q ⊕ h e_i`` = ``pin.integrate``), the residual against an explicit ``g − Σ Jᵀλ`` assembled here
from Pinocchio Jacobians, and against RNEA (``equilibrium.static_residual``).
Units: N for force rows, N·m for torque rows; q perturbations in rad (joints) and m/rad (base).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from seiko_teleop.controller.equilibrium import EquilibriumModel, static_residual
from seiko_teleop.controller.geometry import frame_from_normal

LOCAL = pin.ReferenceFrame.LOCAL
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@pytest.fixture(scope="module")
def eq(robot):
    return EquilibriumModel(robot)


def random_configuration(robot, rng):
    q = pin.neutral(robot.model)
    q[:3] = rng.uniform(-1.0, 1.0, 3)
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    q[7:] = rng.uniform(robot.position_lower, robot.position_upper)
    return q


def random_wrenches(robot, rng, scale=1.0):
    """Plausible stacked wrenches: feet 100–500 N normal, hands 10–60 N (N, N·m)."""
    lam = np.zeros(robot.wrench_size)
    for name, sl in robot.wrench_slices().items():
        if robot.effectors[name].kind == "plane":
            lam[sl] = np.concatenate([rng.normal(0, 30, 2), [rng.uniform(100, 500)], rng.normal(0, 5, 3)])
        else:
            lam[sl] = np.concatenate([rng.normal(0, 5, 2), [rng.uniform(10, 60)]])
    return scale * lam


def random_rotations(rng):
    return {"left_hand": frame_from_normal(rng.normal(size=3)), "right_hand": frame_from_normal(rng.normal(size=3))}


def residual_of(robot, q, lam, rotations, active=None):
    model = EquilibriumModel(robot)
    model.update(q, lam, rotations, active, derivatives=False)
    return model.residual.copy()


def explicit_residual(robot, q, lam, rotations, active=None):
    """``g(q) − Σ J_kᵀ λ_k`` from explicit Jacobians: LOCAL for plane wrenches, LWA linear rows · C for points."""
    model, data = robot.model, robot.model.createData()
    g = pin.computeGeneralizedGravity(model, data, q).copy()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    for i, (name, sl) in enumerate(robot.wrench_slices().items()):
        if active is not None and not active[i]:
            continue
        fid = robot.frame_ids[name]
        if robot.effectors[name].kind == "plane":
            g -= pin.getFrameJacobian(model, data, fid, LOCAL).T @ lam[sl]
        else:
            g -= pin.getFrameJacobian(model, data, fid, LWA)[:3].T @ (rotations[name] @ lam[sl])
    return g


def fd_dq(f, model, q, h=1e-6):
    """Central differences of ``f`` along each tangent direction: (f(q ⊕ h e_i) − f(q ⊖ h e_i)) / 2h."""
    cols = []
    for i in range(model.nv):
        dq = np.zeros(model.nv)
        dq[i] = h
        cols.append((f(pin.integrate(model, q, dq)) - f(pin.integrate(model, q, -dq))) / (2 * h))
    return np.column_stack(cols)


def rel_err(A, B):
    return np.linalg.norm(A - B) / np.linalg.norm(B)


@pytest.mark.parametrize("seed", [0, 1])
def test_gravity_derivative_matches_finite_differences(robot, seed):
    rng = np.random.default_rng(seed)
    model, data = robot.model, robot.model.createData()
    q = random_configuration(robot, rng)
    dg = pin.computeGeneralizedGravityDerivatives(model, data, q).copy()
    fd = fd_dq(lambda x: pin.computeGeneralizedGravity(model, model.createData(), x).copy(), model, q)
    assert np.linalg.norm(dg) > 10.0        # N·m/rad: non-trivial
    assert rel_err(dg, fd) < 1e-5


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_d_residual_dq_matches_finite_differences(robot, eq, seed):
    """Plane wrenches fixed in the moving sole frames, point forces fixed in their world contact frames."""
    rng = np.random.default_rng(10 + seed)
    q, lam, rot = random_configuration(robot, rng), random_wrenches(robot, rng), random_rotations(rng)
    eq.update(q, lam, rot)
    analytic = eq.d_residual_dq.copy()
    fd = fd_dq(lambda x: residual_of(robot, x, lam, rot), robot.model, q)
    assert rel_err(analytic, fd) < 1e-5
    # the contact part alone (∂(−Σ Jᵀλ)/∂q), where the point-force rotation term lives, also matches
    dg = pin.computeGeneralizedGravityDerivatives(robot.model, robot.model.createData(), q)
    fd_g = fd_dq(lambda x: pin.computeGeneralizedGravity(robot.model, robot.model.createData(), x).copy(),
                 robot.model, q)
    assert rel_err(analytic - dg, fd - fd_g) < 1e-5


def test_d_residual_dq_point_forces_only(robot, eq):
    """Only the hands loaded: isolates the world-fixed point-force term −J_linᵀ [φ]× J_ang."""
    rng = np.random.default_rng(7)
    q, rot = random_configuration(robot, rng), random_rotations(rng)
    lam = np.zeros(robot.wrench_size)
    lam[12:18] = rng.normal(0, 40, 6)
    eq.update(q, lam, rot)
    dg = pin.computeGeneralizedGravityDerivatives(robot.model, robot.model.createData(), q)
    contact = eq.d_residual_dq - dg
    fd = fd_dq(lambda x: residual_of(robot, x, lam, rot) - pin.computeGeneralizedGravity(
        robot.model, robot.model.createData(), x), robot.model, q)
    assert np.linalg.norm(fd) > 1.0
    assert rel_err(contact, fd) < 1e-5


@pytest.mark.parametrize("seed", [0, 1])
def test_d_residual_dlambda_matches_finite_differences(robot, eq, seed):
    rng = np.random.default_rng(20 + seed)
    q, lam, rot = random_configuration(robot, rng), random_wrenches(robot, rng), random_rotations(rng)
    eq.update(q, lam, rot)
    h = 1e-3   # F is affine in λ: the central difference is exact up to round-off
    fd = np.column_stack([
        (residual_of(robot, q, lam + h * e, rot) - residual_of(robot, q, lam - h * e, rot)) / (2 * h)
        for e in np.eye(robot.wrench_size)])
    assert rel_err(eq.d_residual_dlambda, fd) < 1e-5
    # and F is exactly affine: F(λ) = F(0) + ∂F/∂λ λ
    np.testing.assert_allclose(eq.residual, residual_of(robot, q, 0 * lam, rot) + eq.d_residual_dlambda @ lam,
                               atol=1e-9)


@pytest.mark.parametrize("derivatives", [True, False])
def test_residual_equals_rnea_and_explicit_jacobians(robot, derivatives):
    rng = np.random.default_rng(30)
    eq = EquilibriumModel(robot)
    for _ in range(3):
        q, lam, rot = random_configuration(robot, rng), random_wrenches(robot, rng), random_rotations(rng)
        eq.update(q, lam, rot, derivatives=derivatives)
        np.testing.assert_allclose(eq.residual, static_residual(robot, q, lam, rot), atol=1e-9)   # N, N·m
        np.testing.assert_allclose(eq.residual, explicit_residual(robot, q, lam, rot), atol=1e-9)


def test_residual_active_mask_drops_inactive_contacts(robot, eq):
    rng = np.random.default_rng(31)
    q, lam, rot = random_configuration(robot, rng), random_wrenches(robot, rng), random_rotations(rng)
    active = np.array([True, False, True, False])
    eq.update(q, lam, rot, active)
    np.testing.assert_allclose(eq.residual, static_residual(robot, q, lam, rot, active), atol=1e-9)
    np.testing.assert_allclose(eq.residual, explicit_residual(robot, q, lam, rot, active), atol=1e-9)
    # ∂F/∂λ still holds every effector's Jacobian (a contact can be enabled next tick)
    full = EquilibriumModel(robot)
    full.update(q, lam, rot)
    np.testing.assert_allclose(eq.d_residual_dlambda, full.d_residual_dlambda, atol=1e-12)


def test_default_posture_gravity_equals_weight(robot):
    """Base force rows of g at rest: the robot's weight m·g along world z (in the base frame, upright)."""
    g = pin.computeGeneralizedGravity(robot.model, robot.model.createData(), robot.q_default)
    np.testing.assert_allclose(g[:3], [0.0, 0.0, robot.total_mass * 9.81], rtol=1e-6, atol=1e-6)


def _slope(eps, err):
    return np.polyfit(np.log(eps), np.log(err), 1)[0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_linearised_equilibrium_is_second_order(robot, eq, seed):
    """Paper eq. (2): F(q ⊕ εΔq, λ + εΔλ) − [F + ε(∂F/∂q Δq + ∂F/∂λ Δλ)] = O(ε²).

    Dropping the (∂Jᵀ/∂q λ)Δq term (∂F/∂q ≈ ∂g/∂q only) leaves a first-order error.
    """
    rng = np.random.default_rng(40 + seed)
    q, lam, rot = random_configuration(robot, rng), random_wrenches(robot, rng), random_rotations(rng)
    eq.update(q, lam, rot)
    F0, A, B = eq.residual.copy(), eq.d_residual_dq.copy(), eq.d_residual_dlambda.copy()
    dg = pin.computeGeneralizedGravityDerivatives(robot.model, robot.model.createData(), q).copy()
    dq = rng.normal(size=robot.nv)
    dq /= np.linalg.norm(dq)                      # unit tangent step (rad, m)
    dlam = random_wrenches(robot, rng, scale=0.2)  # N, N·m
    eps = np.logspace(-1, -4, 7)
    full, gravity_only = [], []
    for e in eps:
        F = residual_of(robot, pin.integrate(robot.model, q, e * dq), lam + e * dlam, rot)
        full.append(np.linalg.norm(F - (F0 + e * (A @ dq + B @ dlam))))
        gravity_only.append(np.linalg.norm(F - (F0 + e * (dg @ dq + B @ dlam))))
    assert _slope(eps, full) == pytest.approx(2.0, abs=0.2)
    assert _slope(eps, gravity_only) == pytest.approx(1.0, abs=0.2)
    assert full[-1] < 1e-3 * gravity_only[-1]      # at ε = 1e-4 the full model is ≫ better
