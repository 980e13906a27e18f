"""Contact stability polytopes C λ + c ≥ 0 (supplement §D, Caron et al. ICRA 2015; seiko-papers.md §1.9).

The linear form (``plane_polytope_matrix``/``point_polytope_matrix``/``polytope_offset``) is checked
against the closed-form conditions (``closed_form_margins``: unilateral, f_max, friction pyramid,
CoP rectangle, Caron's yaw bounds). Wrenches: N and N·m, force first, in the contact frame.
"""

from __future__ import annotations

import numpy as np
import pytest

from seiko_teleop.controller.contacts import (
    PLANE_ROWS,
    POINT_ROWS,
    center_of_pressure,
    closed_form_margins,
    plane_polytope_matrix,
    point_polytope_matrix,
    polytope_offset,
)

MU, X, Y = 0.6, 0.04, 0.03        # Talos feet: friction, CoP half-sizes (m)
F_MIN, F_MAX = 100.0, 1000.0      # N

# which rows of C encode each closed-form condition (module docstring of controller/contacts.py)
ROWS = {"unilateral": [0], "max_normal": [1], "friction_x": [2, 4], "friction_y": [3, 5],
        "cop_x": [6, 8], "cop_y": [7, 9], "yaw_min": [10, 11, 12, 13], "yaw_max": [14, 15, 16, 17]}
POINT_CONDITIONS = ["unilateral", "max_normal", "friction_x", "friction_y"]


def plane_rows(w, f_min=F_MIN, f_max=F_MAX):
    return plane_polytope_matrix(MU, X, Y) @ w + polytope_offset(PLANE_ROWS, f_min, f_max)


def point_rows(f, f_min=10.0, f_max=150.0):
    return point_polytope_matrix(MU) @ f + polytope_offset(POINT_ROWS, f_min, f_max)


def margins(w, f_min=F_MIN, f_max=F_MAX):
    if w.size == 6:
        return closed_form_margins(w, MU, X, Y, f_min, f_max)
    return closed_form_margins(w, MU, f_min=f_min, f_max=f_max)


def random_plane_wrench(rng):
    """Broad distribution around a loaded foot: ≈ half inside, half outside."""
    fz = rng.uniform(-50.0, 1200.0)
    return np.array([*rng.normal(0, 0.4 * abs(fz) + 1, 2), fz, *rng.normal(0, 0.025 * abs(fz) + 0.1, 2),
                     rng.normal(0, 0.02 * abs(fz) + 0.1)])


def boundary_wrench(rng, interior, direction_scale, margin_fn):
    """A wrench on the closed-form boundary: bisection along a random ray from an interior wrench.

    Every closed-form margin is concave in λ (linear minus absolute values), so their minimum
    crosses zero once along the ray.
    """
    d = rng.normal(size=interior.size) * direction_scale
    lo, hi = 0.0, 1.0
    while min(margin_fn(interior + hi * d).values()) >= 0:
        hi *= 2.0
    for _ in range(80):      # interval ≤ 2⁻⁸⁰ of the ray: far below the 1e-7 tests
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if min(margin_fn(interior + mid * d).values()) >= 0 else (lo, mid)
    return interior + lo * d, d


PLANE_INTERIOR = np.array([0.0, 0.0, 500.0, 0.0, 0.0, 0.0])
PLANE_SCALE = np.array([300.0, 300.0, 500.0, 15.0, 20.0, 15.0])
POINT_INTERIOR = np.array([0.0, 0.0, 60.0])
POINT_SCALE = np.array([40.0, 40.0, 60.0])


def test_shapes():
    assert plane_polytope_matrix(MU, X, Y).shape == (18, 6) == (PLANE_ROWS, 6)
    assert point_polytope_matrix(MU).shape == (6, 3) == (POINT_ROWS, 3)
    np.testing.assert_array_equal(polytope_offset(18, F_MIN, F_MAX)[:2], [-F_MIN, F_MAX])
    assert not polytope_offset(18, F_MIN, F_MAX)[2:].any()


def test_rows_equal_the_closed_form_margins_exactly():
    """min over each condition's rows == its closed-form margin (N or N·m), on random wrenches."""
    rng = np.random.default_rng(0)
    for _ in range(2000):
        w = random_plane_wrench(rng)
        r, m = plane_rows(w), margins(w)
        assert set(m) == set(ROWS)
        for name, rows in ROWS.items():
            assert r[rows].min() == pytest.approx(m[name], abs=1e-9), name
        f = w[:3] / 8.0
        r, m = point_rows(f, 10.0, 150.0), margins(f, 10.0, 150.0)
        assert set(m) == set(POINT_CONDITIONS)
        for name in POINT_CONDITIONS:
            assert r[ROWS[name]].min() == pytest.approx(m[name], abs=1e-9), name


def test_membership_equivalence_random_wrenches():
    rng = np.random.default_rng(1)
    inside = 0
    for _ in range(5000):
        w = random_plane_wrench(rng)
        in_poly = bool(np.all(plane_rows(w) >= 0))
        assert in_poly == (min(margins(w).values()) >= 0)
        inside += in_poly
    assert 500 < inside < 4500        # both sides sampled


@pytest.mark.parametrize("kind", ["plane", "point"])
def test_membership_equivalence_near_the_boundary(kind):
    """Wrenches a hair inside/outside the closed-form boundary (min margin ≈ ±1e-4…1e-1 N) classify alike."""
    rng = np.random.default_rng(2 if kind == "plane" else 3)
    interior, scale = (PLANE_INTERIOR, PLANE_SCALE) if kind == "plane" else (POINT_INTERIOR, POINT_SCALE)
    f_min, f_max = (F_MIN, F_MAX) if kind == "plane" else (10.0, 150.0)

    def mfn(w):
        return margins(w, f_min, f_max)
    rows_fn = plane_rows if kind == "plane" else point_rows
    counts = {True: 0, False: 0}
    for _ in range(600):
        w_b, d = boundary_wrench(rng, interior, scale, mfn)
        for t in rng.choice([-1, 1], 4) * 10.0 ** rng.uniform(-6, -3, 4):
            w = w_b + t * d
            m = min(mfn(w).values())
            if abs(m) < 1e-7:
                continue            # too close to call in floating point
            expected = m >= 0
            assert bool(np.all(rows_fn(w, f_min, f_max) >= 0)) == expected, (w, m)
            counts[expected] += 1
    assert counts[True] > 500 and counts[False] > 500


def test_boundary_wrenches_land_on_exactly_one_facet():
    """On one closed-form boundary: exactly one row of C λ + c is ≈ 0, and it is that condition's row."""
    rng = np.random.default_rng(4)
    hit = set()
    for i in range(1500):
        interior = PLANE_INTERIOR.copy()
        interior[2] = (500.0, 130.0, 950.0)[i % 3]     # N: reach the f_min / f_max facets too
        w, _ = boundary_wrench(rng, interior, PLANE_SCALE, margins)
        m = margins(w)
        zero = [k for k, v in m.items() if abs(v) < 1e-7]
        assert len(zero) >= 1
        others = [v for k, v in m.items() if k not in zero]
        if len(zero) != 1 or min(others) < 1e-3:
            continue                # an edge or a vertex: not the generic facet case
        r = plane_rows(w)
        on = np.flatnonzero(np.abs(r) < 1e-6)
        assert len(on) == 1, (zero, r)
        assert on[0] in ROWS[zero[0]]
        assert np.all(np.delete(r, on) > 1e-6)
        hit.add(int(on[0]))
    assert hit == set(range(18)), f"facets never reached: {sorted(set(range(18)) - hit)}"


def test_hand_made_facets():
    """Wrenches built by hand on one face each (values in N and N·m)."""
    fz = 400.0
    cases = {
        # friction cone edge: fx = μ fz
        "friction +x": (np.array([MU * fz, 0, fz, 0, 0, 0]), 4),
        "friction -y": (np.array([0, -MU * fz, fz, 0, 0, 0]), 3),
        # CoP at the front edge of the box: cop_x = −τy/fz = X  → τy = −X fz
        "cop front": (np.array([0, 0, fz, 0, -X * fz, 0]), 8),
        # CoP at the left edge: cop_y = τx/fz = Y
        "cop left": (np.array([0, 0, fz, Y * fz, 0, 0]), 9),
        "cop back-right": (np.array([0, 0, fz, 0, X * fz, 0]), 6),
        "normal min": (np.array([0, 0, F_MIN, 0, 0, 0]), 0),
        "normal max": (np.array([0, 0, F_MAX, 0, 0, 0]), 1),
    }
    for name, (w, row) in cases.items():
        r = plane_rows(w)
        assert abs(r[row]) < 1e-9, name
        assert np.all(np.delete(r, row) > 1e-6), name
    # pure yaw torque at rest: the yaw bound is μ(X+Y) fz (Caron), reached on the rows with all signs
    tz_max = MU * (X + Y) * fz
    w = np.array([0, 0, fz, 0, 0, tz_max])
    r = plane_rows(w)
    assert np.allclose(r[14:18], 0.0, atol=1e-9) and np.all(r[:14] > 0)
    w[5] += 1e-3     # 1 mN·m beyond the bound: outside, on those four rows only
    assert np.all(plane_rows(w)[:14] > 0) and np.all(plane_rows(w)[14:18] < 0)
    m = margins(w)
    assert m["yaw_max"] == pytest.approx(-1e-3, abs=1e-12)


def test_unilateral_rejects_pulling():
    w = np.array([0, 0, -1.0, 0, 0, 0])
    assert plane_rows(w, 0.0, F_MAX)[0] < 0
    assert point_rows(np.array([0, 0, -1.0]), 0.0, 150.0)[0] < 0
    assert np.all(point_rows(np.array([0, 0, 0.0]), 0.0, 150.0) >= 0)   # a free contact (0 N) is inside


def test_point_polytope_is_the_plane_force_part():
    np.testing.assert_array_equal(point_polytope_matrix(MU), plane_polytope_matrix(MU, X, Y)[:6, :3])
    assert not plane_polytope_matrix(MU, X, Y)[:6, 3:].any()


def test_center_of_pressure_hand_made():
    """Forces at known points of the sole: CoP = force-weighted mean of the points (m)."""
    points = np.array([[0.03, 0.02, 0.0], [-0.01, -0.02, 0.0], [0.02, -0.01, 0.0]])   # m, sole frame
    forces = np.array([[5.0, -3.0, 200.0], [0.0, 2.0, 100.0], [-1.0, 0.0, 100.0]])     # N
    f = forces.sum(axis=0)
    tau = sum(np.cross(p, fi) for p, fi in zip(points, forces))      # N·m about the sole origin
    wrench = np.concatenate([f, tau])
    expected = (forces[:, 2] @ points[:, :2]) / forces[:, 2].sum()   # (0.0175, 0.0025)
    np.testing.assert_allclose(center_of_pressure(wrench), expected, atol=1e-12)
    np.testing.assert_allclose(expected, [0.0175, 0.0025], atol=1e-12)
    assert np.all(np.isnan(center_of_pressure(np.array([0, 0, 0.0, 1.0, 1.0, 0]))))
    assert np.all(np.isnan(center_of_pressure(np.array([0, 0, -5.0, 0, 0, 0]))))


def test_cop_box_rows_match_the_cop_helper():
    rng = np.random.default_rng(5)
    for _ in range(500):
        w = random_plane_wrench(rng)
        if w[2] <= 1.0:
            continue
        cop = center_of_pressure(w)
        in_box = abs(cop[0]) <= X and abs(cop[1]) <= Y
        assert in_box == bool(np.all(plane_rows(w)[6:10] >= 0))
