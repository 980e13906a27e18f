"""Contact switching and pushing mode (supplement §E; seiko-papers.md §1.8, §6B.7–8), through ``Retargeter``.

Every tick of the scripted runs is checked against RNEA (``equilibrium.static_residual``) and the
QP's limits (9h–9m), as in tests/test_retargeting.py. Units: m, rad, s, N, N·m.

Tolerances
- Base rows of g − Σ Jᵀλ: 1e-3 N / N·m: the linearised base rows are imposed over one step, the
  nonlinear remainder is ½‖∂²F‖(dt‖v‖)² ≲ 1e-3 (‖∂²F‖ ≲ 2e3 N·m/rad², dt‖v‖ ≲ 1e-3 rad), plus
  the QP tolerance (1e-7 on rates, 2e-10 after × dt). Observed ≤ 5e-5.
- Joint rows vs ``state.torques`` (the QP's linear torque prediction): same bound.
- Joint positions 1e-9 rad (the state is clipped); velocities, torques, polytope rows and wrench
  rates are QP constraints: 1e-6 in their units.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from seiko_teleop import controller
from seiko_teleop.controller import Phase
from seiko_teleop.controller.contacts import center_of_pressure
from seiko_teleop.controller.equilibrium import static_residual
from seiko_teleop.controller.errors import CommandError

G = 9.81   # m/s²


# the per-tick invariants and the startup helper are the retargeting tests' own
from tests.test_retargeting import check_tick, start  # noqa: E402

TOLERANCES = {"base": 1e-3, "joint_rows": 1e-3, "position": 1e-9, "velocity": 1e-6, "torque": 1e-6,
              "torque_rnea": 1e-3, "polytope": 1e-6, "rate": 1e-6, "contact_drift": 1e-5}


def assert_invariants(log):
    for key, tol in TOLERANCES.items():
        values = np.array([tick[key] for tick in log])
        bad = np.flatnonzero(values > tol)
        assert bad.size == 0, (f"{key}: {bad.size} ticks above {tol:g} (worst {values.max():.3g} at tick "
                               f"{values.argmax()}, solver ok there: {log[values.argmax()]['ok']}); "
                               f"first ticks {bad[:5].tolist()}")


def assert_every_tick_solved(log):
    failed = [i for i, tick in enumerate(log) if not tick["ok"]]
    assert not failed, f"{len(failed)} ticks returned ok=False (solver failure), first at ticks {failed[:8]}"


def world_force(robot, rt, name):
    """The contact force on the robot in world axes (N)."""
    f = rt.wrench(name)[:3]
    if robot.effectors[name].kind == "plane":
        return rt.effector_pose(name).rotation @ f
    return rt.contacts[name].rotation @ f


# --- disabling a loaded foot ---------------------------------------------------------------------

DISABLE_SECONDS = 8.5      # > 441 N / 60 N/s = 7.4 s


@pytest.fixture(scope="module")
def disable(robot):
    rt = start(robot)
    f0 = float(rt.wrench("right_foot")[2])
    assert rt.set_contact("right_foot", False) is True
    assert rt.phase("right_foot") is Phase.DISABLING
    log, prev = [], rt.state.wrenches.copy()
    for _ in range(round(DISABLE_SECONDS / robot.dt)):
        before_fz = float(rt.wrench("right_foot")[2])
        rep = rt.step()
        tick = check_tick(robot, rt, rep, prev)
        tick.update(fz=float(rt.wrench("right_foot")[2]), fz_before=before_fz, phase=rt.phase("right_foot"),
                    removed=list(rep.removed), left=rt.wrench("left_foot").copy())
        log.append(tick)
        prev = rt.state.wrenches.copy()
    return rt, f0, log


def test_disable_every_tick_solves(disable):
    assert_every_tick_solved(disable[2])


def test_disable_equilibrium_and_limits_every_tick(disable):
    assert_invariants(disable[2])


def test_disable_force_ramps_down_monotonically_at_the_rate_limit(disable, robot):
    rt, f0, log = disable
    rate = robot.effectors["right_foot"].force_rate          # 60 N/s
    assert rate == 60.0
    assert 300.0 < f0 < 600.0                                # N: about half the weight on each foot
    fz = np.array([f0] + [t["fz"] for t in log if t["phase"] is Phase.DISABLING])
    step = np.diff(fz)
    assert step.max() <= 1e-9, "the normal force went up while unloading"
    assert (-step).max() <= rate * robot.dt + 1e-9           # ≤ 0.12 N per tick
    # and it goes down *at* the limit (the rate constraint is what shapes the transition)
    loaded = fz[:-1] > 5.0
    at_limit = np.abs(step[loaded] + rate * robot.dt) < 1e-6
    assert at_limit.mean() > 0.95, f"only {at_limit.mean():.0%} of the ticks at −60 N/s"


def test_disable_takes_initial_force_over_rate(disable, robot):
    rt, f0, log = disable
    removal = [i for i, t in enumerate(log) if "right_foot" in t["removed"]]
    assert len(removal) == 1, "the foot was never removed" if not removal else "removed twice"
    t_removed = (removal[0] + 1) * robot.dt
    expected = f0 / robot.effectors["right_foot"].force_rate          # 441 N / 60 N/s ≈ 7.4 s
    assert t_removed == pytest.approx(expected, rel=0.10)


def test_disable_stays_in_the_problem_until_unloaded(disable, robot):
    rt, f0, log = disable
    threshold = robot.dt * robot.effectors["right_foot"].force_rate   # 0.12 N
    removal = next(i for i, t in enumerate(log) if t["removed"])
    for t in log[:removal]:
        assert t["phase"] is Phase.DISABLING
        assert t["fz_before"] >= threshold          # not removed while carrying ≥ 0.12 N
    assert log[removal]["fz_before"] < threshold    # removed on the first tick below the threshold
    assert log[removal]["removed"] == ["right_foot"]
    for t in log[removal:]:
        assert t["phase"] is Phase.DISABLED and t["fz"] == 0.0
    assert not rt.wrench("right_foot").any()
    assert list(rt.switcher.active_mask()) == [True, False, False, False]


def test_disable_other_foot_takes_the_load(disable, robot):
    rt, f0, log = disable
    weight = robot.total_mass * G                                     # ≈ 886 N
    assert log[-1]["left"][2] == pytest.approx(weight, rel=0.01)
    # world-frame force balance: the left foot alone carries m·g, nothing horizontal
    np.testing.assert_allclose(world_force(robot, rt, "left_foot"), [0.0, 0.0, weight], atol=0.05 + 1e-3 * weight)
    # moment balance: with one flat foot on z = 0, its CoP lies under the CoM (m)
    data = robot.model.createData()
    com = pin.centerOfMass(robot.model, data, rt.state.q)
    sole = rt.effector_pose("left_foot")
    cop = sole.translation + sole.rotation @ np.append(center_of_pressure(rt.wrench("left_foot")), 0.0)
    np.testing.assert_allclose(cop[:2], com[:2], atol=1e-3)
    X, Y = robot.effectors["left_foot"].cop_half_size
    local = center_of_pressure(rt.wrench("left_foot"))
    assert abs(local[0]) <= X + 1e-9 and abs(local[1]) <= Y + 1e-9


def test_disabling_the_last_support_is_refused(disable, robot):
    rt = disable[0]
    assert rt.phase("right_foot") is Phase.DISABLED
    before = rt.state.copy()
    with pytest.raises(CommandError) as info:
        rt.set_contact("left_foot", False)
    assert info.value.field == "contact.enabled"
    assert "support" in str(info.value) and "left_foot" in str(info.value)
    assert rt.phase("left_foot") is Phase.ENABLED
    np.testing.assert_array_equal(rt.state.q, before.q)
    np.testing.assert_array_equal(rt.state.wrenches, before.wrenches)
    for _ in range(20):
        assert rt.step().ok
    assert rt.phase("left_foot") is Phase.ENABLED


def test_disabling_both_feet_is_refused_while_one_unloads(robot):
    rt = controller.Retargeter(robot)
    assert rt.set_contact("right_foot", False) is True
    q, w = rt.state.q.copy(), rt.state.wrenches.copy()
    with pytest.raises(CommandError) as info:
        rt.set_contact("left_foot", False)
    assert "support" in str(info.value)
    assert rt.phase("left_foot") is Phase.ENABLED and rt.phase("right_foot") is Phase.DISABLING
    np.testing.assert_array_equal(rt.state.q, q)
    np.testing.assert_array_equal(rt.state.wrenches, w)
    # repeated requests are no-ops; re-enabling the unloading contact cancels its unloading, and
    # then it counts as a support again
    assert rt.set_contact("right_foot", False) is False
    assert rt.phase("right_foot") is Phase.DISABLING
    assert rt.set_contact("right_foot", True) is True
    assert rt.phase("right_foot") is Phase.ENABLING
    assert rt.switcher._support_left(exclude="left_foot")


# --- pushing mode ------------------------------------------------------------------------------

PUSH_FORCE, PUSH_LOWER = 30.0, 15.0       # N
PUSH_SECONDS, LOWER_AT = 6.5, 4.5          # s


@pytest.fixture(scope="module")
def push(robot):
    rt = start(robot)
    hand = rt.effector_pose("left_hand").copy()
    assert rt.set_contact("left_hand", True, normal=[-1.0, 0.0, 0.0]) is True    # a wall in front (+x)
    assert rt.phase("left_hand") is Phase.ENABLING
    np.testing.assert_allclose(rt.contacts["left_hand"].rotation[:, 2], [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(rt.frozen["left_hand"].translation, hand.translation, atol=1e-12)
    rt.push("left_hand", PUSH_FORCE)
    log, prev = [], rt.state.wrenches.copy()
    for k in range(round(PUSH_SECONDS / robot.dt)):
        if k == round(LOWER_AT / robot.dt):
            rt.push("left_hand", PUSH_LOWER)
        rep = rt.step()
        tick = check_tick(robot, rt, rep, prev)
        tick.update(hand=rt.wrench("left_hand").copy(), phase=rt.phase("left_hand"),
                    f_min=rt.contacts["left_hand"].f_min,
                    feet={f: rt.wrench(f).copy() for f in ("left_foot", "right_foot")},
                    feet_world={f: world_force(robot, rt, f) for f in ("left_foot", "right_foot")},
                    hand_world=world_force(robot, rt, "left_hand"))
        log.append(tick)
        prev = rt.state.wrenches.copy()
    return rt, hand, log


def test_push_every_tick_solves(push):
    assert_every_tick_solved(push[2])


def test_push_equilibrium_and_limits_every_tick(push):
    assert_invariants(push[2])


def test_push_force_rises_at_the_rate_limit(push, robot):
    log = push[2]
    rate = robot.effectors["left_hand"].force_rate            # 10 N/s
    assert rate == 10.0 and robot.commands.push_force_rate == 10.0
    fn = np.array([t["hand"][2] for t in log[: round(LOWER_AT / robot.dt)]])
    assert np.diff(fn).max() <= rate * robot.dt + 1e-9        # ≤ 0.02 N per tick
    assert np.diff(fn).min() >= -1e-6                          # never backs off on the way up
    t = np.arange(fn.size) * robot.dt
    rising = (fn > 3.0) & (fn < 27.0)
    slope = np.polyfit(t[rising], fn[rising], 1)[0]
    assert slope == pytest.approx(rate, abs=0.3)               # N/s
    t_reach = t[np.argmax(fn > PUSH_FORCE - 0.5)]
    assert t_reach == pytest.approx((PUSH_FORCE - 0.5) / rate, abs=0.3)   # s


def test_push_settles_at_the_commanded_force(push, robot):
    log = push[2]
    settled = np.array([t["hand"] for t in log[round((LOWER_AT - 1.0) / robot.dt): round(LOWER_AT / robot.dt)]])
    assert np.abs(settled[:, 2] - PUSH_FORCE).max() <= 0.5                 # N
    assert np.abs(settled[:, :2]).max() <= 0.5                             # tangential N
    # lowered to 15 N: comes down at the rate limit and settles there
    fn = np.array([t["hand"][2] for t in log[round(LOWER_AT / robot.dt):]])
    assert np.diff(fn).min() >= -robot.effectors["left_hand"].force_rate * robot.dt - 1e-9
    assert fn[-1] == pytest.approx(PUSH_LOWER, abs=0.5)


def test_push_enabling_ratchets_to_enabled(push, robot):
    log = push[2]
    f_min_cfg = robot.effectors["left_hand"].normal_force_min   # 10 N
    for t in log:
        assert t["f_min"] <= t["hand"][2] + 1e-9                  # the bound trails the force
        assert t["f_min"] <= f_min_cfg
    first_enabled = next(i for i, t in enumerate(log) if t["phase"] is Phase.ENABLED)
    assert all(t["phase"] is Phase.ENABLING for t in log[:first_enabled])
    assert log[first_enabled]["hand"][2] >= f_min_cfg - 0.05
    assert all(t["phase"] is Phase.ENABLED for t in log[first_enabled:])
    assert log[-1]["f_min"] == f_min_cfg


def test_push_feet_friction_opposes_the_hand(push, robot):
    """The wall pushes the robot back (−x) with 30 N; the feet push it forward with +30 N in total."""
    rt, hand, log = push
    tick = log[round(LOWER_AT / robot.dt) - 1]
    np.testing.assert_allclose(tick["hand_world"], [-PUSH_FORCE, 0.0, 0.0], atol=0.5)
    feet_x = sum(tick["feet_world"][f][0] for f in ("left_foot", "right_foot"))
    assert feet_x == pytest.approx(-tick["hand_world"][0], abs=0.05)       # N, sagittal balance
    mu = robot.effectors["left_foot"].friction
    for f in ("left_foot", "right_foot"):
        fx, fy, fz = tick["feet"][f][:3]
        assert fx > 0.3 * PUSH_FORCE / 2                                     # both feet share it, forward
        assert abs(fx) <= mu * fz and abs(fy) <= mu * fz                     # within the friction pyramid
    # vertical balance: the feet still carry the weight (the push is horizontal)
    feet_z = sum(tick["feet_world"][f][2] for f in ("left_foot", "right_foot"))
    assert feet_z == pytest.approx(robot.total_mass * G, abs=0.5)


def test_push_hand_stays_on_the_wall(push):
    rt, hand, log = push
    np.testing.assert_allclose(rt.effector_pose("left_hand").translation, hand.translation, atol=1e-5)


def test_solver_failure_on_the_removal_tick_holds_the_state(robot, monkeypatch):
    """A failure on the very tick a contact would be removed: the held state must still be the last
    valid one (q and λ unchanged, so still in equilibrium), not the previous posture with the
    unloading foot's remaining wrench (up to dt·60 N/s = 0.12 N) dropped."""
    rt = start(robot)
    rt.set_contact("right_foot", False)
    threshold = robot.dt * robot.effectors["right_foot"].force_rate
    for _ in range(round(9.0 / robot.dt)):
        assert rt.step().ok
        if rt.wrench("right_foot")[2] < threshold:
            break
    assert rt.phase("right_foot") is Phase.DISABLING and 0.0 < rt.wrench("right_foot")[2] < threshold
    before = rt.state.copy()

    def fail():
        raise controller.SolverError("injected failure")

    monkeypatch.setattr(rt.qp, "solve", fail)
    rep = rt.step()
    assert not rep.ok
    np.testing.assert_array_equal(rt.state.q, before.q)
    np.testing.assert_array_equal(rt.state.wrenches, before.wrenches)
    res = static_residual(robot, rt.state.q, rt.state.wrenches, {n: s.rotation for n, s in rt.contacts.items()},
                          rt.switcher.active_mask())
    assert np.abs(res[:6]).max() < 1e-3          # N, N·m
    monkeypatch.undo()
    for _ in range(10):
        assert rt.step().ok
    assert rt.phase("right_foot") is Phase.DISABLED


# --- cancelling an unloading -----------------------------------------------------------------------

def test_re_enabling_an_unloading_foot_cancels_the_unloading(robot):
    """An enable request during DISABLING stops the unloading: the foot keeps its frozen pose, the
    lower bound ratchets up again and its load comes back; every tick stays in equilibrium (RNEA)."""
    rt = start(robot)
    frozen = rt.frozen["right_foot"].copy()
    f0 = float(rt.wrench("right_foot")[2])
    rt.set_contact("right_foot", False)
    for _ in range(round(2.0 / robot.dt)):                       # 2 s at −60 N/s: ≈ 120 N off
        assert rt.step().ok
    f_cancel = float(rt.wrench("right_foot")[2])
    assert f_cancel == pytest.approx(f0 - 2.0 * 60.0, abs=3.0)
    assert rt.set_contact("right_foot", True) is True          # accepted, not refused
    assert rt.phase("right_foot") is Phase.ENABLING and rt.contacts["right_foot"].f_min == 0.0
    assert rt.frozen["right_foot"].isApprox(frozen, 1e-12)     # the pose is not frozen anew
    assert rt.set_contact("right_foot", True) is False         # a second request changes nothing
    log, prev = [], rt.state.wrenches.copy()
    for _ in range(round(3.0 / robot.dt)):
        rep = rt.step()
        log.append(check_tick(robot, rt, rep, prev))
        prev = rt.state.wrenches.copy()
    assert_every_tick_solved(log)
    assert_invariants(log)
    f_min = robot.effectors["right_foot"].normal_force_min
    assert rt.phase("right_foot") is Phase.ENABLED and rt.contacts["right_foot"].f_min == f_min
    assert float(rt.wrench("right_foot")[2]) > f_cancel + 20.0      # N: the load came back (not unloading)
    drift = np.linalg.norm(rt.effector_pose("right_foot").translation - frozen.translation)
    assert drift < 1e-5                                             # m: the foot never left its pose


def test_unloading_is_cancelled_after_repeated_failures(robot, monkeypatch):
    """A held state repeats the same problem: an unloading the QP cannot continue would freeze the
    retargeting for good. After ABORT_UNLOADING_AFTER_FAILED_TICKS consecutive failures the
    unloading is cancelled (reported, the contact stays enabled) and the next ticks solve."""
    from seiko_teleop.controller.teleop import ABORT_UNLOADING_AFTER_FAILED_TICKS as N
    rt = start(robot)
    rt.set_contact("right_foot", False)
    for _ in range(100):
        assert rt.step().ok
    held = rt.state.copy()

    def fail():
        raise controller.SolverError("injected failure")

    monkeypatch.setattr(rt.qp, "solve", fail)
    reports = [rt.step() for _ in range(N)]
    assert not any(r.ok for r in reports)
    assert [r.aborted for r in reports[:-1]] == [[]] * (N - 1)
    assert rt.phase("right_foot") is Phase.ENABLING and reports[-1].aborted == ["right_foot"]
    assert "right_foot cancelled" in reports[-1].error and rt.aborted_unloadings == 1
    np.testing.assert_array_equal(rt.state.q, held.q)               # still the last valid state
    np.testing.assert_array_equal(rt.state.wrenches, held.wrenches)
    monkeypatch.undo()
    for _ in range(500):
        assert rt.step().ok
    assert rt.failed_ticks == 0 and rt.phase("right_foot") in (Phase.ENABLING, Phase.ENABLED)
    held_fz = float(held.wrenches[rt.slices["right_foot"]][2])       # ≈ 441 − 100 × 0.12 N
    assert float(rt.wrench("right_foot")[2]) > held_fz + 5.0            # N: loading again
