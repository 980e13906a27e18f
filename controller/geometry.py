"""Small SO(3)/SE(3) helpers in the project's convention (docs/conventions.md).

Rotation errors are world-frame axis-angle vectors ``log(R_target · Rᵀ)`` (rad), paired with the
angular rows of LOCAL_WORLD_ALIGNED Jacobians. Quaternions are ``[x, y, z, w]``.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin


def norm(x: np.ndarray) -> float:
    """Euclidean norm of a small vector (``√(x·x)``: the value of ``np.linalg.norm`` at a fraction
    of its call cost, which matters in the 2 ms tick)."""
    return math.sqrt(float(x @ x))


def clamp_norm(v: np.ndarray, radius: float) -> np.ndarray:
    """``v`` scaled down so that its norm is at most ``radius``. A ``v`` whose squared norm
    overflows (components above ~1e154) or with infinite components keeps its direction (the
    infinite components' signs); a NaN stays NaN."""
    n = norm(v)
    if n <= radius or n == 0.0:
        return v
    if not math.isfinite(n):
        big = np.abs(v).max()
        if math.isnan(big):
            return v * math.nan
        u = np.where(np.isinf(v), np.sign(v), 0.0) if math.isinf(big) else v / big
        return u * (radius / norm(u))
    return v * (radius / n)


def rotation_error(R_target: np.ndarray, R: np.ndarray) -> np.ndarray:
    """World-frame axis-angle ``log(R_target Rᵀ)`` (rad) that rotates ``R`` onto ``R_target``."""
    return pin.log3(R_target @ R.T)


def rotate_world(R: np.ndarray, omega_dt: np.ndarray) -> np.ndarray:
    """``exp(ω dt) R``: ``R`` turned by a world-frame rotation vector (rad)."""
    return pin.exp3(omega_dt) @ R


def frame_from_normal(normal: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is the unit ``normal`` (x chosen as close to world x as possible)."""
    z = np.asarray(normal, float)
    z = z / np.linalg.norm(z)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    if abs(z[0]) >= 0.9:  # normal along ±x: keep x along the world z so the frame stays upright
        ref = np.array([0.0, 0.0, 1.0])
    x = ref - z * float(ref @ z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion ``[x, y, z, w]`` (normalised first): the library's one
    conversion, for the ``orientation`` its API takes (:meth:`Retargeter.move`). Everything outside
    the library converts with :mod:`server.rotations` (the controller imports nothing of the runtime)."""
    q = np.asarray(q, float)
    return pin.Quaternion(q[3], q[0], q[1], q[2]).normalized().toRotationMatrix()


