"""Command processing for free effectors (paper eq. 8): ``PoseCommandFilter`` and ``bang_bang_step``.

Shipped settings (talos.toml [commands]): clamp radius 0.03 m / 0.2 rad, 2 Hz low-pass,
bang-bang 0.2 m/s, 2 m/s², 1 rad/s, 3 rad/s² — per axis, as in the SEIKO reference code
(seiko-reference-implementation.md §3 step 7: "per component (position) or per axis-angle
component (orientation)"). Velocities and accelerations are measured by finite differences of
the filter *output* (the target handed to the retargeting), never read from its internals.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from seiko_teleop import controller
from seiko_teleop.controller.commands import Goal, PoseCommandFilter, bang_bang_step

V_LIN, V_ANG = 0.2, 1.0       # m/s, rad/s
A_LIN, A_ANG = 2.0, 3.0       # m/s², rad/s²
R_LIN, R_ANG = 0.03, 0.2      # m, rad


@pytest.fixture
def flt(robot):
    f = PoseCommandFilter(robot.commands, robot.dt)
    f.reset(np.zeros(3), np.eye(3))
    return f


def angle(Ra, Rb):
    return float(np.linalg.norm(pin.log3(Ra @ Rb.T)))


def test_shipped_settings(robot):
    c = robot.commands
    assert (c.max_velocity, c.max_acceleration, c.clamp_radius) == ((V_LIN, V_ANG), (A_LIN, A_ANG), (R_LIN, R_ANG))
    assert c.velocity_timeout == 0.2 and robot.dt == 0.002


# --- bang_bang_step ---------------------------------------------------------------------------

def test_bang_bang_step_bounds_every_step():
    rng = np.random.default_rng(0)
    dt = 0.002
    for _ in range(2000):
        x, target = rng.normal(0, 1, 3), rng.normal(0, 1, 3) * 10.0 ** rng.uniform(-5, 0, 3)
        v = rng.uniform(-V_LIN, V_LIN, 3)
        x2, v2 = bang_bang_step(x, v, x + target, V_LIN, A_LIN, dt)
        assert np.all(np.abs(v2) <= V_LIN + 1e-12)                      # m/s
        assert np.all(np.abs(v2 - v) <= A_LIN * dt + 1e-12)             # m/s per step
        np.testing.assert_allclose(x2, x + v2 * dt, atol=1e-15)


@pytest.mark.parametrize("distance", [1.0, 0.3333, 0.02, 0.005])
def test_bang_bang_reaches_the_target_time_optimally_without_overshoot(distance):
    """From rest: trapezoid T* = d/v + v/a (d ≥ v²/a = 0.02 m) or triangle T* = 2√(d/a).

    The module promises the fastest approach "without overshoot"; allowed: 1 µm, T* + 5 ticks.
    """
    dt = 0.002
    x, v = np.zeros(1), np.zeros(1)
    target = np.array([distance])
    xs = []
    for _ in range(int(10 / dt)):
        x, v = bang_bang_step(x, v, target, V_LIN, A_LIN, dt)
        xs.append(x[0])
        if abs(x[0] - distance) < 1e-12 and v[0] == 0.0:
            break
    t_opt = distance / V_LIN + V_LIN / A_LIN if distance >= V_LIN ** 2 / A_LIN else 2 * np.sqrt(distance / A_LIN)
    assert abs(xs[-1] - distance) < 1e-12 and v[0] == 0.0          # arrived, at rest
    assert max(xs) - distance < 1e-6, f"overshoot {max(xs) - distance:.3g} m"
    assert len(xs) * dt <= t_opt + 5 * dt, f"{len(xs) * dt:.3f} s vs time-optimal {t_opt:.3f} s"
    assert len(xs) * dt >= t_opt - 2 * dt                          # and not faster than physics allows


def test_bang_bang_reverses_a_moving_state_at_the_acceleration_bound():
    dt = 0.002
    x, v = np.zeros(1), np.array([V_LIN])
    for k in range(1, 50):
        x, v = bang_bang_step(x, v, np.array([-1.0]), V_LIN, A_LIN, dt)
        assert v[0] == pytest.approx(V_LIN - k * A_LIN * dt, abs=1e-12)   # brakes from the first step


# --- PoseCommandFilter ------------------------------------------------------------------------

def run_aggressive(flt, seconds, seed, frozen=False):
    """Random far goals at absurd speeds, max-rate velocity streams and jumps of the retargeted pose."""
    rng = np.random.default_rng(seed)
    dt = flt.dt
    desired_p, desired_R = np.zeros(3), np.eye(3)
    ps, Rs = [], []
    t = 0.0
    for k in range(int(seconds / dt)):
        if k % 100 == 0:
            choice = rng.integers(4)
            if choice == 0:
                flt.set_goal(Goal(rng.normal(0, 1, 3), pin.exp3(rng.normal(0, 2, 3)), 10.0, 10.0))
            elif choice == 1:
                flt.goal = None
                flt.set_velocity(np.concatenate([rng.choice([-1, 1], 3) * V_LIN, rng.choice([-1, 1], 3) * V_ANG]), t)
            elif choice == 2:
                flt.set_goal(Goal(-flt.ref_p + rng.normal(0, 0.01, 3), None, 10.0, 10.0))   # reversal
            elif not frozen:
                desired_p = desired_p + rng.normal(0, 0.05, 3)          # retargeted pose jumps 5 cm
                desired_R = pin.exp3(rng.normal(0, 0.2, 3)) @ desired_R
        p, R = flt.update(t, desired_p, desired_R)
        ps.append(p.copy())
        Rs.append(R.copy())
        if not frozen:   # the retargeting follows its target with a lag
            desired_p = desired_p + 0.05 * (p - desired_p)
            desired_R = pin.exp3(0.05 * pin.log3(R @ desired_R.T)) @ desired_R
        t += dt
    return np.array(ps), Rs


@pytest.mark.parametrize("seed", [0, 1])
def test_output_velocity_and_acceleration_never_exceed_the_bounds(flt, seed):
    ps, Rs = run_aggressive(flt, 8.0, seed)
    dt = flt.dt
    v = np.diff(ps, axis=0) / dt                                       # m/s
    a = np.diff(v, axis=0) / dt                                        # m/s²
    w = np.array([pin.log3(Rs[k + 1] @ Rs[k].T) for k in range(len(Rs) - 1)]) / dt   # rad/s (world)
    alpha = np.diff(w, axis=0) / dt                                    # rad/s²
    assert np.abs(v).max() <= V_LIN + 1e-9
    assert np.abs(a).max() <= A_LIN + 1e-6        # FD of FD: 1e-6 m/s² ≈ round-off / dt²
    assert np.abs(w).max() <= V_ANG + 1e-9
    assert np.abs(alpha).max() <= A_ANG + 1e-6
    # the bounds are active (the test is aggressive enough to saturate them)
    assert np.abs(v).max() > 0.99 * V_LIN and np.abs(a).max() > 0.99 * A_LIN
    assert np.abs(alpha).max() > 0.99 * A_ANG
    assert np.linalg.norm(w, axis=1).max() > 0.9 * V_ANG     # the rotation comes within 3 % of its bound


def test_saturated_retargeting_keeps_the_reference_within_the_clamp_radius(flt):
    """Retargeted pose held fixed at the origin, goal 1.1 m and 2.5 rad away: no wind-up."""
    dt = flt.dt
    goal_R = pin.exp3(np.array([0.0, 0.0, 2.5]))
    flt.set_goal(Goal(np.array([1.0, 0.5, 0.0]), goal_R, V_LIN, V_ANG))
    far = []
    for k in range(int(3.0 / dt)):
        p, R = flt.update(k * dt, np.zeros(3), np.eye(3))
        assert np.linalg.norm(flt.ref_p) <= R_LIN + 1e-12                # m
        assert angle(flt.ref_R, np.eye(3)) <= R_ANG + 1e-12                # rad
        # the processed target (low-pass of references inside the ball) stays inside too
        assert np.linalg.norm(p) <= R_LIN + 1e-9 and angle(R, np.eye(3)) <= R_ANG + 1e-9
        far.append(np.linalg.norm(p))
    # and it sits on the ball, toward the goal
    np.testing.assert_allclose(flt.ref_p, R_LIN * np.array([1.0, 0.5, 0.0]) / np.linalg.norm([1.0, 0.5]), atol=1e-9)
    assert far[-1] == pytest.approx(R_LIN, abs=1e-4)
    assert angle(flt.ref_R, np.eye(3)) == pytest.approx(R_ANG, abs=1e-9)


def test_reversing_the_command_moves_the_target_back_immediately(flt):
    """After 3 s saturated toward +x, a goal at −x: the target moves toward −x from the first tick."""
    dt = flt.dt
    flt.set_goal(Goal(np.array([1.0, 0.0, 0.0]), None, V_LIN, V_ANG))
    for k in range(int(3.0 / dt)):
        p, _ = flt.update(k * dt, np.zeros(3), np.eye(3))
    x_sat, ref_sat = p[0], flt.ref_p[0]
    assert x_sat == pytest.approx(R_LIN, abs=1e-4)
    t0 = 3.0
    flt.set_goal(Goal(np.array([-1.0, 0.0, 0.0]), None, V_LIN, V_ANG))
    xs, refs = [x_sat], [ref_sat]
    for k in range(int(1.0 / dt)):
        p, _ = flt.update(t0 + k * dt, np.zeros(3), np.eye(3))
        xs.append(p[0])
        refs.append(flt.ref_p[0])
    xs, refs = np.array(xs), np.array(refs)
    # the reference turns back at the commanded speed on the very first tick (nothing to unwind)
    np.testing.assert_allclose(np.diff(refs[:50]), -V_LIN * dt, atol=1e-12)
    # the target moves back from the first tick on, and keeps moving back
    assert np.all(np.diff(xs[:200]) < 0)
    # it crosses the retargeted pose within ≈ (3 cm / 0.2 m/s) + low-pass lag (0.08 s) + accel (0.1 s)
    t_cross = np.argmax(xs < 0) * dt
    assert 0.1 < t_cross < 0.45
    assert xs[-1] == pytest.approx(-R_LIN, abs=2e-3)                     # saturated on the other side


def test_velocity_stream_expires_after_the_timeout(flt):
    """A 0.1 m/s stream, not renewed, moves the reference 0.1 · 0.2 s = 2 cm, then stops."""
    dt, v = flt.dt, 0.1
    flt.set_velocity(np.array([v, 0, 0, 0, 0, 0.5]), now=0.0)
    refs, angles = [], []
    for k in range(int(0.6 / dt)):
        flt.update(k * dt, flt.ref_p.copy(), flt.ref_R.copy())     # perfect tracking: no clamp
        refs.append(flt.ref_p[0])
        angles.append(pin.log3(flt.ref_R)[2])
    refs = np.array(refs)
    timeout_ticks = round(0.2 / dt)
    assert refs[timeout_ticks + 5] == pytest.approx(v * 0.2, abs=v * dt + 1e-12)     # m
    assert angles[-1] == pytest.approx(0.5 * 0.2, abs=0.5 * dt + 1e-12)             # rad
    np.testing.assert_array_equal(refs[timeout_ticks + 5:], refs[-1])               # stopped
    # renewing it before the timeout keeps it going
    t = 0.6
    for k in range(int(0.5 / dt)):
        if k % 50 == 0:
            flt.set_velocity(np.array([v, 0, 0, 0, 0, 0]), now=t)
        flt.update(t, flt.ref_p.copy(), flt.ref_R.copy())
        t += dt
    assert flt.ref_p[0] == pytest.approx(v * 0.2 + v * 0.5, abs=2 * v * dt)


def test_absolute_goal_is_reached_at_the_requested_speed(flt):
    """Unsaturated (retargeted pose = target): 10 cm at 0.05 m/s takes 2 s, then the target rests on the goal."""
    dt = flt.dt
    goal = np.array([0.1, 0.0, 0.0])
    flt.set_goal(Goal(goal, None, 0.05, V_ANG))
    p = np.zeros(3)
    xs = []
    for k in range(int(4.0 / dt)):
        p, _ = flt.update(k * dt, p.copy(), np.eye(3))
        xs.append(flt.ref_p[0])
    assert np.argmax(np.array(xs) >= goal[0] - 1e-12) * dt == pytest.approx(2.0, abs=2 * dt)
    np.testing.assert_allclose(p, goal, atol=1e-6)                     # m


# --- relative moves through the Retargeter ------------------------------------------------------

def test_relative_move_is_applied_to_the_current_goal_or_reference(robot):
    rt = controller.Retargeter(robot)
    f = rt.filters["left_hand"]
    p0 = rt.effector_pose("left_hand").translation.copy()
    np.testing.assert_allclose(f.ref_p, p0, atol=1e-12)
    rt.move("left_hand", delta=[0.05, 0.0, 0.0], speed=0.1)             # no goal yet: relative to X_ref
    np.testing.assert_allclose(f.goal.position, p0 + [0.05, 0, 0], atol=1e-12)
    rt.move("left_hand", delta=[0.0, 0.03, -0.02], speed=0.1)           # relative to the current goal
    np.testing.assert_allclose(f.goal.position, p0 + [0.05, 0.03, -0.02], atol=1e-12)
    R0 = rt.effector_pose("left_hand").rotation.copy()
    R_goal = pin.exp3(np.array([0.0, 0.0, 0.1])) @ R0                  # turn 0.1 rad about world z
    quat = pin.Quaternion(R_goal).coeffs()                             # x y z w
    rt.move("left_hand", orientation=quat, speed=0.1)                  # orientation only: position goal kept
    np.testing.assert_allclose(f.goal.position, p0 + [0.05, 0.03, -0.02], atol=1e-12)
    np.testing.assert_allclose(f.goal.rotation, R_goal, atol=1e-12)
    # the retargeted hand gets there (reachable: 6 cm from the default posture). Allowed 5 mm /
    # 0.01 rad: the soft pose task (weight 5e3) settles ≈ 2 mm short against the posture term.
    for _ in range(int(4.0 / robot.dt)):
        assert rt.step().ok
    hand = rt.effector_pose("left_hand")
    np.testing.assert_allclose(hand.translation, p0 + [0.05, 0.03, -0.02], atol=5e-3)
    assert angle(hand.rotation, R_goal) < 0.01
    # once the goal is reached, a new delta is relative to that goal
    rt.move("left_hand", delta=[-0.05, 0.0, 0.0], speed=0.1)
    np.testing.assert_allclose(f.goal.position, p0 + [0.0, 0.03, -0.02], atol=1e-12)
