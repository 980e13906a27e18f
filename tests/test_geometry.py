"""controller.geometry: the SO(3) helpers of the tick, against independent expressions (Rodrigues'
formula, finite differences, NumPy) and at the edges the tick guards (overflow, inf, NaN)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from seiko_teleop.controller.geometry import (
    clamp_norm,
    frame_from_normal,
    norm,
    quat_xyzw_to_matrix,
    rotate_world,
    rotation_error,
)

RNG = np.random.default_rng(20261224)


def rodrigues(w: np.ndarray) -> np.ndarray:
    """exp([w]×) written out (Rodrigues' formula), independent of Pinocchio."""
    theta = np.linalg.norm(w)
    if theta < 1e-12:
        return np.eye(3)
    k = w / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(theta) * K + (1 - math.cos(theta)) * K @ K


def random_rotation() -> np.ndarray:
    return rodrigues(RNG.normal(size=3) * 1.2)


def test_norm_is_numpys():
    for x in (RNG.normal(size=3), RNG.normal(size=6) * 1e3, np.zeros(3)):
        assert norm(x) == pytest.approx(np.linalg.norm(x), rel=1e-15, abs=0.0)


def test_rotate_world_is_the_exponential_applied_on_the_left():
    for _ in range(20):
        R, w = random_rotation(), RNG.normal(size=3) * 0.7          # rad
        np.testing.assert_allclose(rotate_world(R, w), rodrigues(w) @ R, atol=1e-12)


def test_rotation_error_rotates_R_onto_the_target():
    for _ in range(20):
        R, w = random_rotation(), RNG.uniform(-1, 1, 3) * 1.0       # |w| < π: the log is w itself
        R_target = rodrigues(w) @ R
        e = rotation_error(R_target, R)
        np.testing.assert_allclose(e, w, atol=1e-10)                 # rad, world frame
        np.testing.assert_allclose(rotate_world(R, e), R_target, atol=1e-10)


def test_rotation_error_rate_is_minus_the_world_angular_velocity_at_zero_error():
    """d/dt log(R_t (exp(ω t) R)ᵀ) at R_t = R is −ω (world frame): the sign the angular rows of the
    LOCAL_WORLD_ALIGNED Jacobians pair with. Central finite difference, h = 1e-6 s."""
    h = 1e-6
    for _ in range(10):
        R, omega = random_rotation(), RNG.normal(size=3)           # rad/s
        d = (rotation_error(R, rotate_world(R, omega * h)) - rotation_error(R, rotate_world(R, -omega * h))) / (2 * h)
        np.testing.assert_allclose(d, -omega, atol=1e-6)


@pytest.mark.filterwarnings("ignore:overflow encountered")    # (the case tested: x·x overflows)
def test_clamp_norm_keeps_direction_at_the_edges():
    v = np.array([3.0, 4.0, 0.0])
    np.testing.assert_allclose(clamp_norm(v, 10.0), v)               # inside: unchanged
    np.testing.assert_allclose(clamp_norm(v, 1.0), v / 5.0, atol=1e-15)
    big = np.array([1e200, -1e200, 0.0])                             # x·x overflows to inf
    np.testing.assert_allclose(clamp_norm(big, 2.0), [math.sqrt(2), -math.sqrt(2), 0.0], atol=1e-12)
    inf = np.array([np.inf, 1.0, -np.inf])                           # the infinite components' signs
    np.testing.assert_allclose(clamp_norm(inf, 1.0), [1 / math.sqrt(2), 0.0, -1 / math.sqrt(2)], atol=1e-15)
    assert np.isnan(clamp_norm(np.array([np.nan, 1.0, 0.0]), 1.0)).all()


@pytest.mark.parametrize("normal", [[0, 0, 1], [-1, 0, 0], [1, 0, 0], [0, 1, 0], [0.3, -0.2, 0.9],
                                    [0.95, 0.1, 0.0], [0, 0, -1]])
def test_frame_from_normal_is_a_rotation_with_z_along_the_normal(normal):
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    R = frame_from_normal(np.asarray(normal, float) * 3.0)           # any length
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(R[:, 2], n, atol=1e-12)
    if abs(n[0]) >= 0.9:                                             # a wall: x axis up (world z)
        assert R[2, 0] > 0.9
    else:                                                            # x axis as close to world x as can be
        x_ref = np.array([1.0, 0, 0]) - n * n[0]
        np.testing.assert_allclose(R[:, 0], x_ref / np.linalg.norm(x_ref), atol=1e-12)


def test_quaternion_is_xyzw_and_normalised():
    s = math.sqrt(0.5)
    np.testing.assert_allclose(quat_xyzw_to_matrix(np.array([0, 0, s, s])),          # +90° about z
                               [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    for _ in range(10):
        w = RNG.normal(size=3)
        theta = np.linalg.norm(w)
        q = np.concatenate([np.sin(theta / 2) * w / theta, [np.cos(theta / 2)]])
        np.testing.assert_allclose(quat_xyzw_to_matrix(q * 7.5), rodrigues(w), atol=1e-12)   # scaled: same
