"""Contact wrench polytopes: the linear stability conditions ``C λ + c ≥ 0``.

Wrenches are force first, in the contact frame (z along the surface normal, applied by the
environment on the robot): plane ``λ = [fx fy fz τx τy τz]`` (N, N·m about the frame origin),
point ``λ = [fx fy fz]`` (N). ``X``/``Y`` are the half-lengths of the allowed CoP rectangle along
the contact frame's x and y (m); ``μ`` is the friction coefficient of a square pyramid.

Plane, 18 rows (each ``≥ 0``):
 0 unilateral ``fz − f_min``;  1 ``f_max − fz``;  2–5 friction ``±fx + μ fz``, ``±fy + μ fz``;
 6–9 CoP ``∓τy + X fz``, ``±τx + Y fz``;  10–17 Caron et al.'s yaw bounds
 ``τz_min = −μ(X+Y)fz + |Y fx − μτx| + |X fy − μτy| ≤ τz ≤ μ(X+Y)fz − |Y fx + μτx| − |X fy + μτy| = τz_max``.
Point, 6 rows: rows 0–5 of the plane.
"""

from __future__ import annotations

import numpy as np

PLANE_ROWS = 18
POINT_ROWS = 6


def plane_polytope_matrix(mu: float, half_x: float, half_y: float) -> np.ndarray:
    """The 18×6 matrix ``C`` of a rectangular plane contact (rows as in the module docstring)."""
    fx, fy, fz, tx, ty, tz = range(6)
    C = np.zeros((PLANE_ROWS, 6))
    C[0, fz] = 1.0
    C[1, fz] = -1.0
    C[2, [fx, fz]] = [1.0, mu]
    C[3, [fy, fz]] = [1.0, mu]
    C[4, [fx, fz]] = [-1.0, mu]
    C[5, [fy, fz]] = [-1.0, mu]
    C[6, [ty, fz]] = [-1.0, half_x]
    C[7, [tx, fz]] = [1.0, half_y]
    C[8, [ty, fz]] = [1.0, half_x]
    C[9, [tx, fz]] = [-1.0, half_y]
    row = 10
    # τz − τz_min ≥ 0 : τz + μ(X+Y)fz − s1 (Y fx − μτx) − s2 (X fy − μτy) ≥ 0 for all signs s1, s2
    # τz_max − τz ≥ 0 : −τz + μ(X+Y)fz − s1 (Y fx + μτx) − s2 (X fy + μτy) ≥ 0
    for sign_tz, sign_mu in ((1.0, -1.0), (-1.0, 1.0)):
        for s1 in (1.0, -1.0):
            for s2 in (1.0, -1.0):
                C[row, tz] = sign_tz
                C[row, fz] = mu * (half_x + half_y)
                C[row, fx] = -s1 * half_y
                C[row, tx] = -s1 * sign_mu * mu
                C[row, fy] = -s2 * half_x
                C[row, ty] = -s2 * sign_mu * mu
                row += 1
    return C


def point_polytope_matrix(mu: float) -> np.ndarray:
    """The 6×3 matrix ``C`` of a point contact."""
    return plane_polytope_matrix(mu, 0.0, 0.0)[:POINT_ROWS, :3]


def polytope_offset(rows: int, f_min: float, f_max: float) -> np.ndarray:
    """The offset ``c`` (rows,) for normal-force bounds ``f_min ≤ fz ≤ f_max`` (N)."""
    c = np.zeros(rows)
    c[0] = -f_min
    c[1] = f_max
    return c


def closed_form_margins(wrench: np.ndarray, mu: float, half_x: float = 0.0, half_y: float = 0.0,
                        f_min: float = 0.0, f_max: float = np.inf) -> dict[str, float]:
    """Margins (≥ 0 when satisfied) of each stability condition, evaluated in closed form.

    Independent of :func:`plane_polytope_matrix`; used to check it. A 3-vector is a point force.
    """
    w = np.asarray(wrench, float)
    fx, fy, fz = w[:3]
    out = {
        "unilateral": fz - f_min,
        "max_normal": f_max - fz,
        "friction_x": mu * fz - abs(fx),
        "friction_y": mu * fz - abs(fy),
    }
    if w.size == 6:
        tx, ty, tz = w[3:]
        tz_min = -mu * (half_x + half_y) * fz + abs(half_y * fx - mu * tx) + abs(half_x * fy - mu * ty)
        tz_max = mu * (half_x + half_y) * fz - abs(half_y * fx + mu * tx) - abs(half_x * fy + mu * ty)
        out.update({
            "cop_x": half_x * fz - abs(ty),
            "cop_y": half_y * fz - abs(tx),
            "yaw_min": tz - tz_min,
            "yaw_max": tz_max - tz,
        })
    return out


#: N, normal force under which a plane contact's centre of pressure is undefined (reported NaN / null)
COP_MIN_NORMAL_FORCE = 1.0


def center_of_pressure(wrench: np.ndarray) -> np.ndarray:
    """CoP ``[−τy/fz, τx/fz]`` (m) in the contact frame of a plane wrench ``[fx fy fz τx τy τz]``;
    NaN when ``fz`` is at most :data:`COP_MIN_NORMAL_FORCE` (an unloaded sole)."""
    fz = wrench[2]
    if not fz > COP_MIN_NORMAL_FORCE:
        return np.full(2, np.nan)
    return np.array([-wrench[4] / fz, wrench[3] / fz])
