"""Rotation conversions at the bus and viewer borders, in NumPy alone (no project imports).

The project's convention (docs/conventions.md): quaternions ``[x, y, z, w]``, rotation matrices
3×3 acting on column vectors, roll-pitch-yaw ``R = Rz(yaw) Ry(pitch) Rx(roll)``. MuJoCo and viser
write quaternions ``[w, x, y, z]``: :func:`xyzw_to_wxyz` / :func:`wxyz_to_xyzw` are the only
reorderings. This module is the one implementation outside the controller library: the UI
(which must not import ``controller`` or ``sim``), the simulator's MuJoCo border, the recorder and
the producers of the bus messages use it; ``controller.geometry`` re-exports it for the maths.
"""

from __future__ import annotations

import numpy as np

IDENTITY_XYZW = np.array([0.0, 0.0, 0.0, 1.0])


def _unit(q) -> np.ndarray | None:
    q = np.asarray(q, float).reshape(4)
    n = float(np.linalg.norm(q))
    return q / n if n > 1e-12 and np.isfinite(n) else None


def xyzw_to_wxyz(q) -> np.ndarray:
    """``[x, y, z, w]`` → ``[w, x, y, z]`` (normalised; a zero quaternion gives the identity)."""
    u = _unit(q)
    u = IDENTITY_XYZW if u is None else u
    return np.array([u[3], u[0], u[1], u[2]])


def wxyz_to_xyzw(q) -> np.ndarray:
    """``[w, x, y, z]`` → ``[x, y, z, w]`` (normalised; a zero quaternion gives the identity)."""
    u = _unit(q)
    return IDENTITY_XYZW.copy() if u is None else np.array([u[1], u[2], u[3], u[0]])


def xyzw_to_matrix(q) -> np.ndarray:
    """Rotation matrix of a quaternion ``[x, y, z, w]`` (normalised first; zero → identity)."""
    u = _unit(q)
    if u is None:
        return np.eye(3)
    x, y, z, w = u
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def matrix_to_xyzw(R) -> np.ndarray:
    """Unit quaternion ``[x, y, z, w]`` of a rotation matrix, with ``w ≥ 0`` (:func:`matrices_to_xyzw`)."""
    return matrices_to_xyzw(R)[0]


def matrices_to_xyzw(R) -> np.ndarray:
    """``(n, 4)`` unit quaternions ``[x, y, z, w]`` of ``n`` rotation matrices (any shape of ``9 n``
    numbers), each with ``w ≥ 0``. Shepperd's method: per matrix the largest of the four squared
    components is taken first, so there is no division by a small one."""
    R = np.asarray(R, float).reshape(-1, 3, 3)
    d = np.diagonal(R, axis1=1, axis2=2)
    t = d[:, 0] + d[:, 1] + d[:, 2]
    k = np.argmax(np.column_stack([d, t]), axis=1)
    q = np.empty((len(R), 4))
    sel = k == 3
    if sel.any():
        Rs = R[sel]
        s = 2.0 * np.sqrt(np.maximum(1.0 + t[sel], 1e-300))
        q[sel] = np.column_stack([Rs[:, 2, 1] - Rs[:, 1, 2], Rs[:, 0, 2] - Rs[:, 2, 0], Rs[:, 1, 0] - Rs[:, 0, 1],
                                  0.25 * s * s]) / s[:, None]
    for i in range(3):
        sel = k == i
        if not sel.any():
            continue
        j, m = (i + 1) % 3, (i + 2) % 3
        Rs = R[sel]
        s = 2.0 * np.sqrt(np.maximum(1.0 + Rs[:, i, i] - Rs[:, j, j] - Rs[:, m, m], 1e-300))
        qs = np.empty((len(Rs), 4))
        qs[:, i] = 0.25 * s
        qs[:, j] = (Rs[:, j, i] + Rs[:, i, j]) / s
        qs[:, m] = (Rs[:, m, i] + Rs[:, i, m]) / s
        qs[:, 3] = (Rs[:, m, j] - Rs[:, j, m]) / s
        q[sel] = qs
    q /= np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
    q[q[:, 3] < 0] *= -1.0
    return q


def matrix_to_wxyz(R) -> np.ndarray:
    """``[w, x, y, z]`` of a rotation matrix (MuJoCo, viser)."""
    return xyzw_to_wxyz(matrix_to_xyzw(R))


def rpy_to_matrix(rpy) -> np.ndarray:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)`` of roll-pitch-yaw angles (rad)."""
    r, p, y = (float(a) for a in np.asarray(rpy, float).reshape(3))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def as_rotation(value) -> np.ndarray | None:
    """A 3×3 finite rotation from a nested list (a message's ``rotation``), or ``None``."""
    if value is None:
        return None
    try:
        R = np.asarray(value, float)
    except (TypeError, ValueError):
        return None
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        return None
    return R
