"""SEIKO Retargeting through the operator API (``controller.Retargeter``): paper eq. 9, §6B.6.

Every tick of the scripted runs is checked against an independent evaluation of the full
nonlinear quasi-static equilibrium (RNEA, ``equilibrium.static_residual``) and against every limit
the QP is meant to enforce (9h–9m). Units: m, rad, s, N, N·m.

Tolerances
- Base rows of g − Σ Jᵀλ (must vanish): 1e-3 N / N·m. The QP imposes the *linearised* base rows
  over one step, so the nonlinear residual after the step is the second-order remainder
  ½‖∂²F‖(dt‖v‖)² ≲ ½ · 2e3 N·m/rad² · (0.002 s · 0.5 rad/s)² = 1e-3, plus the QP tolerance
  (eps_abs 1e-7 on rates → 2e-10 after × dt). Observed ≤ 5e-5.
- Joint rows vs ``state.torques`` (the QP's linear prediction τ⁺ = F_j + dt A_j x): same bound.
- Joint positions: the state is clipped, 1e-9 rad. Velocities, torques, polytope rows and wrench
  rates are QP constraints: 1e-6 in their units (the solver tolerance is 1e-7 on rates).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest

from seiko_teleop import controller
from seiko_teleop.controller.contacts import (
    center_of_pressure,
    plane_polytope_matrix,
    point_polytope_matrix,
    polytope_offset,
)
from seiko_teleop.controller.equilibrium import static_residual
from seiko_teleop.controller.errors import CommandError, SolverError

BASE_TOL = 1e-3      # N, N·m (see module docstring)
JOINT_TOL = 1e-3     # N·m
QP_TOL = 1e-6        # rad/s, N·m, N, N/s


def start(robot):
    """A Retargeter after its 2 s startup ramp (rates fade in over robot.startup_ramp after reset)."""
    rt = controller.Retargeter(robot)
    for _ in range(round(robot.startup_ramp / robot.dt)):
        assert rt.step().ok
    assert rt.ramp == 1.0
    return rt


_POLYTOPES: dict[tuple, np.ndarray] = {}     # (kind, μ, X, Y) → C, built once per process (not per tick)


def polytope_rows(robot, rt, name):
    """C λ + c of one in-contact effector, with its current normal-force bounds (N, N·m)."""
    e, s = robot.effectors[name], rt.contacts[name]
    key = (e.kind, e.friction, *e.cop_half_size) if e.kind == "plane" else (e.kind, e.friction)
    if key not in _POLYTOPES:
        _POLYTOPES[key] = plane_polytope_matrix(e.friction, *e.cop_half_size) if e.kind == "plane" \
            else point_polytope_matrix(e.friction)
    C = _POLYTOPES[key]
    return C @ rt.wrench(name) + polytope_offset(C.shape[0], s.f_min, s.f_max)


class ScratchDataModel(pin.Model):
    """A copy of a pinocchio model whose ``createData()`` hands back one scratch ``Data``: the
    every-tick RNEA check (``static_residual``, unchanged) then skips allocating a Talos ``Data``
    per call (≈ 2 ms of its ≈ 3 ms). Safe because ``static_residual`` recomputes everything it
    reads (forward kinematics, then RNEA) before reading it; the results are identical."""

    def __init__(self, model: pin.Model):
        super().__init__(model)
        self._scratch = pin.Model.createData(self)

    def createData(self):  # noqa: N802 - pinocchio's name
        return self._scratch


_SCRATCH: dict[int, tuple] = {}


def scratch_robot(robot):
    """``robot`` with a :class:`ScratchDataModel` (one per robot object, kept)."""
    if id(robot) not in _SCRATCH:
        _SCRATCH[id(robot)] = (robot, dataclasses.replace(robot, model=ScratchDataModel(robot.model)))
    return _SCRATCH[id(robot)][1]


def check_tick(robot, rt, report, prev_wrenches):
    """Per-tick invariants of the retargeted state; every value is a violation (≤ 0 is fine) or an error."""
    st = rt.state
    rotations = {n: s.rotation for n, s in rt.contacts.items()}
    res = static_residual(scratch_robot(robot), st.q, st.wrenches, rotations, rt.switcher.active_mask())
    qj = st.q[7:]
    out = {
        "ok": report.ok,
        "base": float(np.abs(res[:6]).max()),
        "joint_rows": float(np.abs(res[6:] - st.torques).max()),
        "position": float(max((robot.position_lower - qj).max(), (qj - robot.position_upper).max())),
        "velocity": float((np.abs(st.velocity[6:]) - robot.velocity_limit).max()),
        "torque": float((np.abs(st.torques) - robot.torque_limit).max()),
        "torque_rnea": float((np.abs(res[6:]) - robot.torque_limit).max()),
        "polytope": 0.0, "rate": 0.0, "contact_drift": 0.0,
    }
    for name, s in rt.contacts.items():
        e, sl = robot.effectors[name], rt.slices[name]
        if not s.in_contact:
            continue
        out["polytope"] = max(out["polytope"], float(-polytope_rows(robot, rt, name).min()))
        fd_rate = (st.wrenches[sl] - prev_wrenches[sl]) / robot.dt
        out["rate"] = max(out["rate"], float((np.abs(fd_rate) - e.rate_limits).max()),
                          float((np.abs(st.wrench_rates[sl]) - e.rate_limits).max()))
        # (9h) an enabled contact stays where it was frozen
        frozen, pose = rt.frozen[name], rt.effector_pose(name)
        out["contact_drift"] = max(out["contact_drift"], float(np.linalg.norm(pose.translation - frozen.translation)))
    return out


def test_the_scratch_data_model_gives_the_same_residual_as_a_fresh_data(robot):
    """check_tick's RNEA through :class:`ScratchDataModel` equals ``static_residual`` with its own new
    ``Data``, bit for bit, over random postures and wrenches called back to back (no state carried)."""
    rng = np.random.default_rng(3)
    fast = scratch_robot(robot)
    assert fast.model.createData() is fast.model.createData() and fast.model.nv == robot.model.nv
    rotations = {n: pin.Quaternion(*rng.normal(size=4)).normalized().matrix() for n in robot.effectors}
    for _ in range(5):
        q = pin.randomConfiguration(robot.model, -np.ones(robot.model.nq), np.ones(robot.model.nq))
        w = rng.normal(scale=200.0, size=robot.wrench_size)                   # N, N·m
        active = rng.random(len(robot.effectors)) < 0.7
        np.testing.assert_array_equal(static_residual(fast, q, w, rotations, active),
                                      static_residual(robot, q, w, rotations, active))


TOLERANCES = {"base": BASE_TOL, "joint_rows": JOINT_TOL, "position": 1e-9, "velocity": QP_TOL, "torque": QP_TOL,
              "torque_rnea": JOINT_TOL, "polytope": QP_TOL, "rate": QP_TOL, "contact_drift": 1e-5}


def assert_invariants(log, keys=tuple(TOLERANCES)):
    for key in keys:
        values = np.array([tick[key] for tick in log])
        bad = np.flatnonzero(values > TOLERANCES[key])
        assert bad.size == 0, (f"{key}: {bad.size} ticks above {TOLERANCES[key]:g} (worst {values.max():.3g} "
                               f"at tick {values.argmax()}, solver ok there: {log[values.argmax()]['ok']}); "
                               f"first ticks {bad[:5].tolist()}")


def assert_every_tick_solved(log):
    failed = [i for i, tick in enumerate(log) if not tick["ok"]]
    assert not failed, f"{len(failed)} ticks returned ok=False (solver failure), first at ticks {failed[:8]}"


# --- reaching far: feasibility saturation (§6B.6) -----------------------------------------------

REACH_GOAL = np.array([1.2, 0.3, 0.6])   # m, world: far in front of and below the left shoulder
REACH_SECONDS = 7.0


@pytest.fixture(scope="module")
def reach(robot):
    rt = start(robot)
    hand0 = rt.effector_pose("left_hand").translation.copy()
    rt.move("left_hand", position=REACH_GOAL, speed=0.2)
    log, prev = [], rt.state.wrenches.copy()
    for _ in range(round(REACH_SECONDS / robot.dt)):
        target = rt.targets["left_hand"]
        rep = rt.step()
        tick = check_tick(robot, rt, rep, prev)
        pose = rt.effector_pose("left_hand")
        tick["hand"] = pose.translation.copy()
        tick["target"] = rt.targets["left_hand"].translation.copy()
        tick["target_used_before"] = target.translation.copy()
        tick["target_angle"] = float(np.linalg.norm(pin.log3(rt.targets["left_hand"].rotation @ pose.rotation.T)))
        tick["cop"] = {f: center_of_pressure(rt.wrench(f)) for f in ("left_foot", "right_foot")}
        log.append(tick)
        prev = rt.state.wrenches.copy()
    return rt, hand0, log


def test_reach_every_tick_solves(reach):
    assert_every_tick_solved(reach[2])


def test_reach_nonlinear_equilibrium_every_tick(reach):
    assert_invariants(reach[2], ("base", "joint_rows"))


def test_reach_limits_every_tick(reach):
    assert_invariants(reach[2], ("position", "velocity", "torque", "torque_rnea", "polytope", "rate",
                                 "contact_drift"))


def test_reach_saturates_short_of_the_goal(reach, robot):
    rt, hand0, log = reach
    hand = np.array([t["hand"] for t in log])
    assert np.linalg.norm(hand[-1] - hand0) > 0.4                 # it did reach out (m)
    assert np.linalg.norm(hand[-1] - REACH_GOAL) > 0.10           # but stops short of the goal
    # saturated: over the last second the hand creeps by < 2 cm while the goal is > 10 cm away
    assert np.linalg.norm(hand[-1] - hand[-round(1.0 / robot.dt)]) < 0.02
    # some limit is what stops it (a joint at a position or torque bound, or a CoP at the box edge)
    st = rt.state
    at_position = np.minimum(st.q[7:] - robot.position_lower, robot.position_upper - st.q[7:]) < 1e-3
    at_torque = np.abs(st.torques) > robot.torque_limit - 1e-3
    assert at_position.any() or at_torque.any()


def test_reach_processed_target_stays_near_the_retargeted_pose(reach, robot):
    """Anti-windup through the whole stack: the target handed to the QP stays within the clamp
    radius (3 cm, 0.2 rad) of the retargeted hand, + 3 mm for the low-pass / bang-bang lag and the
    hand's own motion during the tick (≤ 0.2 m/s · 2 ms = 0.4 mm). Observed max: 29.9 mm."""
    log = reach[2]
    lin = np.array([np.linalg.norm(t["target"] - t["hand"]) for t in log])
    ang = np.array([t["target_angle"] for t in log])
    assert lin.max() <= 0.03 + 0.003, f"max {lin.max():.4f} m at tick {lin.argmax()}"
    assert ang.max() <= 0.2 + 0.01
    # the goal itself is ~0.4 m away at the end: the target did not wind up toward it
    assert np.linalg.norm(log[-1]["target"] - REACH_GOAL) > 0.1


def test_reach_feet_cop_stays_in_the_box(reach, robot):
    for foot in ("left_foot", "right_foot"):
        X, Y = robot.effectors[foot].cop_half_size
        cop = np.array([t["cop"][foot] for t in reach[2]])
        assert np.all(np.isfinite(cop))
        assert np.abs(cop[:, 0]).max() <= X + 1e-9 and np.abs(cop[:, 1]).max() <= Y + 1e-9    # m
    # the CoP moved forward under the reaching arm, and saturates at the front edge of the box
    # (paper Fig. 6: the desired CoP stops at its 4 cm bound)
    final = reach[2][-1]["cop"]
    assert final["left_foot"][0] > reach[2][0]["cop"]["left_foot"][0] + 0.005
    assert max(final["left_foot"][0], final["right_foot"][0]) == pytest.approx(
        robot.effectors["left_foot"].cop_half_size[0], abs=1e-3)


def test_reach_free_hands_carry_no_force(reach):
    """Free effectors: wrench rate pinned to 0 (N); what is left is the reset solve's round-off."""
    rt = reach[0]
    assert np.abs(rt.wrench("left_hand")).max() < 1e-6 and np.abs(rt.wrench("right_hand")).max() < 1e-6
    assert not rt.state.wrench_rates[rt.slices["left_hand"]].any()


# --- bad commands are refused, the running state is kept ----------------------------------------

NAN = float("nan")
BAD_COMMANDS = {
    "NaN position": (lambda rt: rt.move("left_hand", position=[NAN, 0.3, 0.9]), "move.position", "finite"),
    "inf delta": (lambda rt: rt.move("left_hand", delta=[0.0, math.inf, 0.0]), "move.delta", "finite"),
    "position of 2 numbers": (lambda rt: rt.move("left_hand", position=[0.5, 0.3]), "move.position", "3"),
    "unknown effector (move)": (lambda rt: rt.move("left_knee", position=[0.5, 0.3, 0.9]), "move.effector",
                                "left_knee"),
    "unknown effector (push)": (lambda rt: rt.push("tail", 20.0), "push.effector", "tail"),
    "unknown effector (contact)": (lambda rt: rt.set_contact("nose", True), "contact.effector", "nose"),
    "unknown effector (velocity)": (lambda rt: rt.set_velocity("elbow", [0.0, 0.0, 0.1]), "velocity.effector",
                                    "elbow"),
    "push on a free effector": (lambda rt: rt.push("right_hand", 20.0), "push.effector", "not an enabled contact"),
    "negative force": (lambda rt: rt.push("left_foot", -5.0), "push.normal_force", "≥ 0"),
    "NaN force": (lambda rt: rt.push("left_foot", NAN), "push.normal_force", "finite"),
    "force above the contact max": (lambda rt: rt.push("left_foot", 1500.0), "push.normal_force", "1000"),
    "speed zero": (lambda rt: rt.move("left_hand", position=[0.5, 0.3, 0.9], speed=0.0), "move.speed", "0"),
    "speed negative": (lambda rt: rt.move("left_hand", position=[0.5, 0.3, 0.9], speed=-0.1), "move.speed", "0"),
    "speed above max": (lambda rt: rt.move("left_hand", position=[0.5, 0.3, 0.9], speed=0.5), "move.speed", "0.2"),
    "zero-length normal": (lambda rt: rt.set_contact("right_hand", True, normal=[0.0, 0.0, 0.0]), "contact.normal",
                           "zero"),
    "NaN normal": (lambda rt: rt.set_contact("right_hand", True, normal=[NAN, 0.0, 1.0]), "contact.normal",
                   "finite"),
    "normal on a plane contact": (lambda rt: rt.set_contact("right_foot", True, normal=[0, 0, 1.0]),
                                  "contact.normal", "plane"),
    "enabled not a bool": (lambda rt: rt.set_contact("right_hand", "yes"), "contact.enabled", "true or false"),
    "move a contact": (lambda rt: rt.move("left_foot", delta=[0.0, 0.0, 0.05]), "move.effector", "in contact"),
    "velocity above max": (lambda rt: rt.set_velocity("left_hand", [0.3, 0.0, 0.0]), "velocity.linear", "0.2"),
    "position and delta": (lambda rt: rt.move("left_hand", position=[0.5, 0.3, 0.9], delta=[0, 0, 0.1]), "move",
                           "position or delta"),
    "zero quaternion": (lambda rt: rt.move("left_hand", orientation=[0, 0, 0, 0.0]), "move.orientation", "zero"),
    "angular speed zero": (lambda rt: rt.move("left_hand", position=[0.5, 0.3, 0.9], angular_speed=0.0),
                           "move.angular_speed", "0"),
    "angular speed negative": (lambda rt: rt.move("left_hand", position=[0.5, 0.3, 0.9], angular_speed=-0.3),
                               "move.angular_speed", "0"),
    "angular speed NaN": (lambda rt: rt.move("left_hand", position=[0.5, 0.3, 0.9], angular_speed=NAN),
                          "move.angular_speed", "finite"),
}


def snapshot(rt):
    st = rt.state
    f = rt.filters["left_hand"]
    return {"q": st.q.copy(), "wrenches": st.wrenches.copy(), "torques": st.torques.copy(),
            "phases": {n: s.phase for n, s in rt.contacts.items()},
            "push": {n: s.push_force for n, s in rt.contacts.items()},
            "goal": (f.goal.position.copy(), f.goal.speed, f.goal.angular_speed),
            "velocity_expires": {n: fl.velocity_expires for n, fl in rt.filters.items()}}


def assert_same(a, b):
    for key in ("q", "wrenches", "torques"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert a["phases"] == b["phases"] and a["push"] == b["push"]
    np.testing.assert_array_equal(a["goal"][0], b["goal"][0])
    assert a["goal"][1:] == b["goal"][1:]
    assert a["velocity_expires"] == b["velocity_expires"]


@pytest.fixture(scope="module")
def running_module(robot):
    rt = start(robot)
    goal = rt.effector_pose("left_hand").translation + [0.15, 0.0, -0.1]   # reachable, 0.18 m away
    rt.move("left_hand", position=goal, speed=0.1)
    for _ in range(50):
        assert rt.step().ok
    return rt, goal


@pytest.fixture
def running(running_module):
    """A retargeting in motion: the left hand moving at 0.1 m/s toward a reachable goal. The valid
    command is re-issued for every test, so a bad command wrongly accepted by one test does not
    leak into the next."""
    rt, goal = running_module
    rt.move("left_hand", position=goal, speed=0.1)
    return rt


@pytest.mark.parametrize("case", list(BAD_COMMANDS))
def test_bad_command_is_refused_and_the_state_kept(running, case):
    rt = running
    command, field, text = BAD_COMMANDS[case]
    before = snapshot(rt)
    with pytest.raises(CommandError) as info:
        command(rt)
    assert info.value.field == field
    assert text in str(info.value), str(info.value)
    assert_same(snapshot(rt), before)
    # it keeps running from the same state: the hand keeps moving toward its valid goal
    hand = rt.effector_pose("left_hand").translation.copy()
    goal = rt.filters["left_hand"].goal.position
    for _ in range(20):
        assert rt.step().ok
    moved = rt.effector_pose("left_hand").translation
    assert np.linalg.norm(goal - moved) < np.linalg.norm(goal - hand) - 1e-3      # m


# --- solver failures: a defined safe behaviour --------------------------------------------------

@pytest.fixture
def moving(robot):
    rt = start(robot)
    rt.move("left_hand", position=rt.effector_pose("left_hand").translation + [0.1, 0.0, -0.05], speed=0.1)
    for _ in range(50):
        assert rt.step().ok
    return rt


def held(rt, before, report):
    assert report.ok is False and report.status == "solver_failure" and report.error
    np.testing.assert_array_equal(rt.state.q, before.q)
    np.testing.assert_array_equal(rt.state.wrenches, before.wrenches)
    np.testing.assert_array_equal(rt.state.torques, before.torques)
    assert not rt.state.velocity.any() and not rt.state.wrench_rates.any()


def test_injected_solver_error_holds_the_state_and_recovers(moving, monkeypatch, robot):
    rt = moving
    before, faults = rt.state.copy(), rt.faults

    def fail():
        raise SolverError("injected failure")

    monkeypatch.setattr(rt.qp, "solve", fail)
    for k in range(3):
        rep = rt.step()                    # never raises
        held(rt, before, rep)
        assert "injected" in rep.error
        assert rt.faults == faults + k + 1
    monkeypatch.undo()
    hand = rt.effector_pose("left_hand").translation.copy()
    for _ in range(50):
        assert rt.step().ok
    assert rt.faults == faults + 3
    assert np.linalg.norm(rt.effector_pose("left_hand").translation - hand) > 1e-3   # moving again (m)
    res = static_residual(robot, rt.state.q, rt.state.wrenches, {n: s.rotation for n, s in rt.contacts.items()},
                          rt.switcher.active_mask())
    assert np.abs(res[:6]).max() < BASE_TOL


def test_infeasible_qp_holds_the_state_and_recovers(moving, robot):
    """An impossible normal-force bound (f_min 2000 N > f_max 1000 N) for one tick: infeasible QP."""
    rt = moving
    before, faults = rt.state.copy(), rt.faults
    s = rt.contacts["left_foot"]
    f_min = s.f_min
    s.f_min = 2000.0
    rep = rt.step()
    s.f_min = f_min
    held(rt, before, rep)
    assert rt.faults == faults + 1
    for _ in range(50):
        assert rt.step().ok
    assert rt.faults == faults + 1


def test_after_a_failure_the_next_tick_is_a_cold_start(moving, monkeypatch):
    """teleop.step promises a cold start after a failure (``qp.initialised = False``). A failed
    solve leaves an arbitrary iterate (e.g. an infeasibility certificate) in the solver's results;
    a cold start must not depend on it."""
    rt = moving
    real_solve = rt.qp.solve

    def fail():
        raise SolverError("injected failure")

    monkeypatch.setattr(rt.qp, "solve", fail)
    assert not rt.step().ok
    monkeypatch.setattr(rt.qp, "solve", real_solve)
    results = rt.qp.qp.results          # what a failed solve can leave behind
    results.x[:] = 1e3
    results.y[:] = 1e6
    results.z[:] = 1e6
    reports = [rt.step() for _ in range(5)]
    assert all(r.ok for r in reports), [r.error for r in reports]


def test_reset_refuses_a_zero_quaternion_or_normal_naming_the_field(robot):
    """Both used to be divided by their zero norm, and the NaN posture made the static inverse
    dynamics spin; now the reset is refused and the previous state kept."""
    rt = controller.Retargeter(robot)
    q_before = rt.state.q.copy()
    q = robot.q_default.copy()
    q[3:7] = 0.0
    with pytest.raises(controller.CommandError) as info:
        rt.reset(q, ["left_foot", "right_foot"])
    assert info.value.field == "initial.q" and "zero length" in info.value.reason
    with pytest.raises(controller.CommandError) as info:
        rt.reset(robot.q_default, ["left_foot", "right_foot", "left_hand"], {"left_hand": [0.0, 0.0, 0.0]})
    assert info.value.field == "initial.normals.left_hand"
    with pytest.raises(controller.CommandError) as info:
        rt.reset(robot.q_default, ["left_foot", "right_foot", "left_hand"], {"left_hand": [np.nan, 0.0, 1.0]})
    assert info.value.field == "initial.normals.left_hand"
    np.testing.assert_array_equal(rt.state.q, q_before)
    assert rt.step().ok
