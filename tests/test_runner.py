"""Scenario runner in kinematic mode: shipped scenarios, events, refusals, the on_tick hook, metrics."""

import json

import numpy as np
import pytest

from seiko_teleop.controller import Phase
from seiko_teleop.server.runner import ScenarioRunner
from seiko_teleop.server.scenario import load_scenario, parse_scenario
from tests.paper_runs import KINEMATIC_GROUP, Trace, kinematic

G = 9.81

def scenario(events, duration=2.0, **extra):
    return parse_scenario({"name": "test", "duration": duration, "events": events, **extra})


def weight(robot):
    return robot.total_mass * G


# --- shipped scenarios ------------------------------------------------------------------------------
def shared_run(test):
    """A test on a whole kinematic run shared with tests/test_shipped_scenarios.py: slow, one xdist group."""
    return pytest.mark.slow(pytest.mark.xdist_group(KINEMATIC_GROUP)(test))


@pytest.fixture(scope="module")
def hand_push():
    """The whole kinematic run of ``hand_push`` (tests/paper_runs.py, the invariant sweep's run)."""
    return kinematic("hand_push")[:3]


@shared_run
def test_hand_push_runs_cleanly(hand_push):
    _, m, trace = hand_push
    assert m["solver_failures"] == 0 and all(trace.ok)
    assert m["rejected_commands"] == [] and m["ignored_events"] == []
    assert m["sim_time_s"] == pytest.approx(40.0) and m["ticks"] == 20000 and len(trace.t) == 20000
    assert m["fell"] is False and m["realtime_factor"] > 0


@shared_run
def test_hand_push_reaches_each_force_target(hand_push):
    _, m, trace = hand_push
    fz = np.array(trace.force["left_hand"])[:, 2]
    for t, target in [(13.9, 40.0), (19.9, 50.0), (27.9, 75.0), (40.0, 27.0)]:
        assert fz[trace.at(t)] == pytest.approx(target, abs=0.5), t
    assert m["contacts"]["left_hand"]["final_desired_force"][2] == pytest.approx(27.0, abs=0.5)
    assert m["contacts"]["left_hand"]["phase"] == "enabled" and m["contacts"]["left_hand"]["enabled"] is True
    # the normal force rises at no more than the push rate (10 N/s) + the hand's force rate margin
    assert np.max(np.diff(fz)) <= 10.0 * 0.002 + 1e-6


@shared_run
def test_hand_push_hand_touches_the_wall_and_stays(hand_push):
    runner, _, trace = hand_push
    p = np.array(trace.pos["left_hand"])
    assert p[trace.at(6.0), 0] == pytest.approx(0.57, abs=0.01)
    assert np.ptp(p[trace.at(6.1):, :], axis=0).max() < 1e-3     # frozen while in contact (m)
    assert [c["to"] for c in runner.phase_changes if c["effector"] == "left_hand"] == ["enabling", "enabled"]


@shared_run
def test_hand_push_forces_hold_the_weight(hand_push, robot):
    runner, m, _ = hand_push
    rt = runner.retargeter
    # world force of each contact: sole frame rotation for the feet, contact frame for the hand
    total = sum(rt.effector_pose(n).rotation @ rt.desired_wrench(n)[:3] for n in ("left_foot", "right_foot"))
    total = total + rt.contacts["left_hand"].rotation @ rt.desired_wrench("left_hand")
    assert total[2] == pytest.approx(weight(robot), rel=1e-3)
    assert abs(total[0]) < 0.5 and abs(total[1]) < 0.5               # horizontal balance (N)


@pytest.fixture(scope="module")
def left_hand_reach():
    return kinematic("left_hand_reach")[:3]


def test_left_hand_reach_first_half_without_solver_failures(robot):
    m = ScenarioRunner("left_hand_reach", robot=robot).run(duration=6.0)
    assert m["solver_failures"] == 0 and m["rejected_commands"] == []
    p = m["effectors"]["left_hand"]["final_desired_position"]
    assert p[0] > 0.75 and p[2] < 0.85                               # forward and down (m)


@shared_run
def test_left_hand_reach_saturates_and_keeps_the_balance(left_hand_reach, robot):
    runner, m, trace = left_hand_reach
    p = np.array(trace.pos["left_hand"])
    assert np.linalg.norm(p[-1] - [1.2, 0.3, 0.6]) > 0.15           # far target not reached
    assert np.linalg.norm(p[-1] - p[trace.at(11.0)]) < 0.01          # the hand has stopped (m)
    target = np.array(m["effectors"]["left_hand"]["final_target_position"])
    assert np.linalg.norm(target - p[-1]) < 0.04 + 1e-6              # target clamped near the hand
    fz = sum(np.array(trace.force[n])[-1][2] for n in ("left_foot", "right_foot"))
    assert fz == pytest.approx(weight(robot), rel=1e-3)
    assert m["rejected_commands"] == [] and m["sim_time_s"] == pytest.approx(12.0)


@shared_run
def test_left_hand_reach_without_solver_failures(left_hand_reach):
    assert left_hand_reach[1]["solver_failures"] == 0


@shared_run
def test_foot_lift_lifts_the_foot_and_puts_it_back():
    _, m, trace = kinematic("foot_lift")[:3]
    assert m["solver_failures"] == 0 and m["rejected_commands"] == []
    phases = [(round(c["time"], 1), c["to"]) for c in m["phase_changes"] if c["effector"] == "right_foot"]
    assert [p for _, p in phases] == ["disabling", "disabled", "enabling", "enabled"]
    assert 7.0 < phases[1][0] < 9.5                                   # ~440 N at 60 N/s
    z = np.array(trace.pos["right_foot"])[:, 2]
    assert z[trace.at(14.0)] == pytest.approx(0.10, abs=0.005)
    assert abs(z[-1]) < 0.002
    assert m["contacts"]["right_foot"]["phase"] == "enabled"


def test_foot_lift_unloads_the_right_foot_at_the_rate_limit(robot):
    trace = Trace(("left_foot", "right_foot"))
    m = ScenarioRunner("foot_lift", robot=robot).run(duration=2.0, on_tick=trace)
    f = np.array(trace.force["right_foot"])[:, 2]
    t0, t1 = 1.1, 2.0
    i0, i1 = trace.at(t0), trace.at(t1)
    assert trace.phase["right_foot"][i1] is Phase.DISABLING
    assert m["phase_changes"][0] == {"time": pytest.approx(1.002), "effector": "right_foot",
                                     "from": "enabled", "to": "disabling"}
    # 60 N/s scaled by the retargeting's start-up ramp t / 2 s: the drop is ∫ 60 t/2 dt
    rate, ramp = robot.effectors["right_foot"].force_rate, robot.startup_ramp
    assert f[i0] - f[i1] == pytest.approx(rate / (2 * ramp) * (t1**2 - t0**2), rel=0.01)


# --- the runner's mechanics ------------------------------------------------------------------------
def test_on_tick_is_called_after_every_step(robot):
    seen = []
    runner = ScenarioRunner(scenario([], duration=0.1), robot=robot)
    m = runner.run(on_tick=lambda r: seen.append((r.time, r.tick, r.last_report.status, r.retargeter.time)))
    assert len(seen) == 50 == m["ticks"]
    assert [s[1] for s in seen] == list(range(1, 51))
    assert np.allclose([s[0] for s in seen], 0.002 * np.arange(1, 51))
    assert np.allclose([s[3] for s in seen], [s[0] for s in seen])
    assert {s[2] for s in seen} == {"solved"}


def test_events_are_applied_at_their_time(robot):
    move = {"at": 0.5, "move": {"effector": "left_hand", "delta": [0.0, 0.0, 0.05], "speed": 0.1}}
    trace = Trace(("left_hand",))
    runner = ScenarioRunner(scenario([move], duration=2.0), robot=robot)
    m = runner.run(on_tick=trace)
    z = np.array(trace.pos["left_hand"])[:, 2]
    assert np.ptp(z[:trace.at(0.5)]) < 5e-4 and z[-1] - z[0] == pytest.approx(0.05, abs=0.005)
    assert m["events_applied"] == 1 and m["events_not_reached"] == 0


def test_disabling_both_feet_is_refused_and_the_run_goes_on(robot):
    events = [{"at": 0.2, "contact": {"effector": "left_foot", "enabled": False}},
              {"at": 0.3, "contact": {"effector": "right_foot", "enabled": False}},
              {"at": 0.4, "move": {"effector": "left_hand", "delta": [0, 0, 0.02]}}]
    supports = []
    runner = ScenarioRunner(scenario(events, duration=1.0), robot=robot)
    m = runner.run(on_tick=lambda r: supports.append(r.retargeter.contacts["right_foot"].phase))
    (rej,) = m["rejected_commands"]
    assert rej["event"] == 1 and rej["time"] == pytest.approx(0.3) and rej["field"] == "contact.enabled"
    assert "without a support contact" in rej["message"]
    assert m["sim_time_s"] == pytest.approx(1.0) and m["ticks"] == 500 and m["events_applied"] == 2
    assert set(supports) == {Phase.ENABLED}                           # the right foot holds at every tick
    assert m["contacts"]["right_foot"]["enabled"] is True
    assert m["contacts"]["left_foot"]["phase"] == "disabling"


def test_runtime_refusal_of_a_move_on_an_unloading_foot_and_cancelling_the_unloading(robot):
    # after the 2 s startup ramp (rates fade in after reset): unload for 1 s, then re-enable
    events = [{"at": 2.0, "contact": {"effector": "right_foot", "enabled": False}},
              {"at": 2.5, "move": {"effector": "right_foot", "delta": [0, 0, 0.05]}},
              {"at": 3.0, "contact": {"effector": "right_foot", "enabled": True}}]
    fz = []
    m = ScenarioRunner(scenario(events, duration=4.5), robot=robot).run(
        on_tick=lambda r: fz.append(float(r.retargeter.wrench("right_foot")[2])))
    assert [(r["event"], r["field"]) for r in m["rejected_commands"]] == [(1, "move.effector")]
    assert "in contact" in m["rejected_commands"][0]["message"]
    # re-enabling cancelled the unloading: the force fell at 60 N/s until 3 s, then came back up
    k0, k1 = round(2.0 / robot.dt), round(3.0 / robot.dt)
    assert fz[k1 - 1] == pytest.approx(fz[k0 - 1] - 60.0, abs=3.0)      # N unloaded in 1 s
    assert fz[-1] > fz[k1 - 1] + 20.0                                    # N loaded again after it
    assert m["contacts"]["right_foot"]["phase"] in ("enabling", "enabled") and m["events_applied"] == 2


def test_override_force_is_what_the_runner_reports(robot):
    events = [{"at": 0.1, "override_force": {"left_foot": [1.0, 2.0, 460.0], "right_foot": [0, 0, 425.0]}}]
    runner = ScenarioRunner(scenario(events, duration=0.2), robot=robot)
    m = runner.run()
    assert m["contacts"]["left_foot"]["final_desired_force"] == [1.0, 2.0, 460.0]
    assert m["contacts"]["left_foot"]["override"] is True
    assert runner.retargeter.wrench("left_foot")[2] != 460.0          # the retargeting state is untouched


def test_velocity_event_streams_for_its_duration(robot):
    events = [{"at": 0.2, "velocity": {"effector": "right_hand", "linear": [0, 0, -0.05], "duration": 1.0}}]
    runner = ScenarioRunner(scenario(events, duration=2.5), robot=robot)
    z0 = runner.retargeter.effector_pose("right_hand").translation[2]
    m = runner.run()
    dz = m["effectors"]["right_hand"]["final_desired_position"][2] - z0
    assert dz == pytest.approx(-0.05, abs=0.01) and runner.commands.streams == {}


def test_disturbance_and_controller_events_in_kinematic_mode(robot):
    events = [{"at": 0.1, "disturbance": {"body": "torso_2_link", "force": [30, 0, 0], "duration": 0.2}},
              {"at": 0.2, "controller": {"mode": "seiko"}},
              {"at": 0.3, "controller": {"mode": "kinematic"}}]
    m = ScenarioRunner(scenario(events, duration=0.5, model_error={"mass_scale": 1.1}), robot=robot).run()
    assert [(i["event"], i["kind"]) for i in m["ignored_events"]] == [(0, "disturbance")]
    assert "no physics in kinematic mode" in m["ignored_events"][0]["note"]
    (rej,) = m["rejected_commands"]
    assert rej["event"] == 1 and "needs physics" in rej["message"] and rej["field"] == "controller.mode"
    assert m["events_applied"] == 1 and "model_error ignored: no physics in kinematic mode" in m["notes"]


@pytest.mark.parametrize("mode", ["open_loop", "admittance", "seiko"])
def test_closed_loop_modes_run_with_physics(robot, mode):
    """Controllers other than kinematic run on the MuJoCo robot: standing 0.5 s, the measured sole
    normal forces carry the weight above the sensor sites (854 N for Talos) within 2 %."""
    runner = ScenarioRunner(scenario([], controller=mode), robot=robot)
    assert runner.physics and runner.mode == mode
    m = runner.run(duration=0.5)
    assert not m["fell"] and m["solver_failures"] == 0 and m["controller_faults"] == 0
    fz = sum(m["contacts"][f]["final_measured_force"][2] for f in ("left_foot", "right_foot"))
    assert fz == pytest.approx(854.1, rel=0.02)
    assert m["timing_ms"]["controller"]["median"] >= 0.0
    kin = ScenarioRunner(scenario([], controller=mode), robot=robot, controller="kinematic")
    assert kin.mode == "kinematic" and not kin.physics


def test_shortened_run_reports_the_events_not_reached(robot):
    m = ScenarioRunner("hand_push", robot=robot).run(duration=0.5)
    assert m["sim_time_s"] == pytest.approx(0.5) and m["events_not_reached"] == 6 and m["events_applied"] == 0
    assert "6 event(s) after the end of the run were not applied" in m["notes"]


def test_metrics_keys_and_values(robot):
    m = ScenarioRunner(load_scenario("left_hand_reach"), robot=robot).run(duration=0.4)
    json.dumps(m)                                                     # serialisable
    for key in ("scenario", "controller", "sim_time_s", "wall_time_s", "realtime_factor", "timing_ms", "contacts",
                "fell", "solver_failures", "rejected_commands"):
        assert key in m
    t = m["timing_ms"]["retargeting"]
    assert 0 < t["median"] <= t["p99"] <= t["max"]
    assert m["realtime_factor"] == pytest.approx(m["sim_time_s"] / m["wall_time_s"])
    assert m["scenario"] == "left_hand_reach" and m["controller"] == "kinematic" and m["fell"] is False
    lf = m["contacts"]["left_foot"]
    assert set(lf) == {"final_desired_force", "final_desired_torque", "enabled", "phase", "override"}
    assert "final_desired_torque" not in m["contacts"]["left_hand"]
    assert lf["enabled"] is True and lf["phase"] == "enabled" and lf["final_desired_force"][2] > 300


def test_a_runner_runs_once(robot):
    runner = ScenarioRunner(scenario([], duration=0.01), robot=robot)
    runner.run()
    with pytest.raises(RuntimeError, match="runs once"):
        runner.run()
    with pytest.raises(ValueError, match="duration"):
        ScenarioRunner(scenario([]), robot=robot).run(duration=float("nan"))
