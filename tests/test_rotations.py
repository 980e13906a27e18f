"""server.rotations (the one set of quaternion / rotation conversions outside the controller
library, NumPy only) against Pinocchio's, an independent implementation."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from seiko_teleop.server.rotations import (
    as_rotation,
    matrices_to_xyzw,
    matrix_to_wxyz,
    matrix_to_xyzw,
    rpy_to_matrix,
    wxyz_to_xyzw,
    xyzw_to_matrix,
    xyzw_to_wxyz,
)


def test_conversions_match_pinocchio_to_1e_12():
    rng = np.random.default_rng(3)
    for _ in range(500):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = pin.Quaternion(q[3], q[0], q[1], q[2]).toRotationMatrix()
        assert np.allclose(xyzw_to_matrix(q), R, atol=1e-12)
        assert np.allclose(xyzw_to_matrix(3.0 * q), R, atol=1e-12)            # normalised first
        assert np.allclose(matrix_to_xyzw(R), q * np.sign(q[3]), atol=1e-12)  # w ≥ 0
        assert np.allclose(matrix_to_wxyz(R), xyzw_to_wxyz(q * np.sign(q[3])), atol=1e-12)
        assert np.allclose(wxyz_to_xyzw(xyzw_to_wxyz(q)), q, atol=1e-15)
        rpy = rng.uniform(-np.pi, np.pi, 3)
        assert np.allclose(rpy_to_matrix(rpy), pin.rpy.rpyToMatrix(rpy), atol=1e-12)


def test_half_turns_and_degenerate_inputs():
    for R in (np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])):
        assert np.allclose(xyzw_to_matrix(matrix_to_xyzw(R)), R, atol=1e-12)   # the trace is −1 for the half turns
    assert np.allclose(xyzw_to_matrix([0, 0, 0, 0]), np.eye(3))
    assert np.allclose(xyzw_to_wxyz([0, 0, 0, 0]), [1, 0, 0, 0]) and np.allclose(wxyz_to_xyzw([0] * 4), [0, 0, 0, 1])
    assert as_rotation([[1, 0], [0, 1]]) is None and as_rotation([[np.nan] * 3] * 3) is None
    assert as_rotation(None) is None and np.allclose(as_rotation(np.eye(3).tolist()), np.eye(3))


def test_a_batch_of_matrices_gives_each_one_s_quaternion():
    """matrices_to_xyzw (the recorder's 3D view: every geometry of a frame at once) against
    Pinocchio's quaternion of each matrix, with all four Shepperd branches in the batch."""
    rng = np.random.default_rng(5)
    qs = rng.normal(size=(300, 4))
    qs /= np.linalg.norm(qs, axis=1, keepdims=True)
    mats = [pin.Quaternion(q[3], q[0], q[1], q[2]).toRotationMatrix() for q in qs]
    mats += [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]), np.eye(3)]
    batch = matrices_to_xyzw(np.array(mats))
    assert batch.shape == (len(mats), 4) and np.all(batch[:, 3] >= 0)
    expected = [pin.Quaternion(R).coeffs() for R in mats]             # [x, y, z, w]
    for got, want, R in zip(batch, expected, mats, strict=True):
        assert abs(abs(got @ want) - 1.0) < 1e-12                        # the same unit quaternion up to sign
        assert np.allclose(xyzw_to_matrix(got), R, atol=1e-12)
    assert np.array_equal(batch[7], matrix_to_xyzw(mats[7]))
