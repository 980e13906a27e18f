"""The viser border: viser's handles take quaternions ``wxyz``, the project and the bus ``xyzw``
(docs/conventions.md). The conversions are :mod:`server.rotations` (NumPy only: the UI imports
neither ``controller`` nor ``sim``), under the names ``web/`` uses.
"""

from __future__ import annotations

from seiko_teleop.server.rotations import as_rotation, matrix_to_wxyz, wxyz_to_xyzw, xyzw_to_matrix, xyzw_to_wxyz

mat_to_wxyz = matrix_to_wxyz          # viser quaternion of a rotation matrix
xyzw_to_mat = xyzw_to_matrix          # rotation matrix of a bus quaternion

__all__ = ["as_rotation", "mat_to_wxyz", "wxyz_to_xyzw", "xyzw_to_mat", "xyzw_to_wxyz"]
