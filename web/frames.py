"""Frame and quaternion conversions at the viser border.

The project uses ``[x, y, z, w]`` quaternions (docs/conventions.md); viser's handles take ``wxyz``.
Every conversion between the two happens here and nowhere else in ``web/``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def xyzw_to_wxyz(q) -> np.ndarray:
    """Project quaternion ``[x, y, z, w]`` → viser ``[w, x, y, z]`` (normalised)."""
    q = np.asarray(q, float)
    n = np.linalg.norm(q)
    q = q / n if n > 1e-12 else np.array([0.0, 0.0, 0.0, 1.0])
    return np.array([q[3], q[0], q[1], q[2]])


def wxyz_to_xyzw(q) -> np.ndarray:
    """viser ``[w, x, y, z]`` → project ``[x, y, z, w]`` (normalised)."""
    q = np.asarray(q, float)
    n = np.linalg.norm(q)
    q = q / n if n > 1e-12 else np.array([1.0, 0.0, 0.0, 0.0])
    return np.array([q[1], q[2], q[3], q[0]])


def mat_to_wxyz(R) -> np.ndarray:
    """viser quaternion of a rotation matrix."""
    c = pin.Quaternion(np.asarray(R, float)).coeffs()   # x y z w
    return xyzw_to_wxyz(c)


def xyzw_to_mat(q) -> np.ndarray:
    """Rotation matrix of a project quaternion ``[x, y, z, w]``."""
    x, y, z, w = (float(v) for v in np.asarray(q, float) / max(np.linalg.norm(q), 1e-12))
    return pin.Quaternion(w, x, y, z).toRotationMatrix()


def rpy_to_mat(rpy) -> np.ndarray:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)`` (docs/scenarios.md ``box.rpy``)."""
    return pin.rpy.rpyToMatrix(np.asarray(rpy, float))


def as_rotation(value) -> np.ndarray | None:
    """A 3×3 rotation from a nested list (the control state's ``rotation``), or ``None``."""
    if value is None:
        return None
    R = np.asarray(value, float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        return None
    return R
