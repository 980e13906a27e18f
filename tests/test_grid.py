"""The grid's pieces without Dask: the grid file, the seeded targets, each run's scenario, the effort
override (one table for the retargeting, the controller and MuJoCo), the unmodelled payload and the
stop at a fall (MuJoCo, real runs)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from seiko_teleop.controller.pipeline import ControlPipeline
from seiko_teleop.controller.robot import RobotConfigError, load_robot, robot_from_config
from seiko_teleop.server.grid.generator import Run, build_scenario, effector_start, far_targets, runs
from seiko_teleop.server.grid.spec import GRIDS_DIR, load_grid, parse_grid
from seiko_teleop.server.grid.task import run_task
from seiko_teleop.server.runner import ScenarioRunner
from seiko_teleop.server.scenario import ScenarioError, parse_scenario
from seiko_teleop.sim import Simulation

G = 9.81


@pytest.fixture(scope="module")
def fig7():
    return load_grid("fig7")


def fig7_data() -> dict:
    return yaml.safe_load((GRIDS_DIR / "fig7.yaml").read_text())


# --- the grid file ----------------------------------------------------------------------------
def test_fig7_file_is_the_papers_grid(fig7):
    assert fig7.rows.values == [2, 10, 20, 30, 40] and fig7.rows.scale == 0.01   # cm/s → m/s
    assert fig7.columns.values == [0, 2, 5, 10, 12] and fig7.columns.key == "scenario.model_error.payload.mass"
    assert [m.name for m in fig7.modes] == ["open_loop", "no_torque_limits", "full"]
    assert [m.torque_limits for m in fig7.modes] == [True, False, True]
    assert fig7.trials == 10 and fig7.scenario["controller_gains"]["gain_d"] == 0.02
    assert len(runs(fig7)) == 750                        # 5 speeds × 5 masses × 10 trials × 3 modes
    # the paper's overall successes, 30/250, 135/250, 181/250 (0.12 / 0.54 / 0.72)
    paper = [sum(map(sum, fig7.paper.counts[m])) for m in ("open_loop", "no_torque_limits", "full")]
    assert paper == [30, 135, 181]
    # the paper's robot: the reference's arm and torso efforts (talos_stump.urdf), the payload at the wrist
    ref = fig7.load_robot()
    efforts = {j: ref.effort_limit[ref.joint_names.index(j)] for j in
               ("torso_1_joint", "arm_left_1_joint", "arm_left_4_joint", "arm_left_5_joint", "arm_left_7_joint")}
    assert efforts == {"torso_1_joint": 200.0, "arm_left_1_joint": 100.0, "arm_left_4_joint": 70.0,
                       "arm_left_5_joint": 20.0, "arm_left_7_joint": 8.0}                   # N·m
    assert ref.effort_limit[ref.joint_names.index("leg_left_4_joint")] == 300.0          # legs: the URDF's
    assert fig7.scenario["model_error"]["payload"]["at"] == "wrist"
    # the 40 cm/s row: the grid's command bound is 0.4 m/s, Talos's own stays the reference's 0.2 m/s
    assert ref.commands.max_velocity == (0.4, 1.0)
    assert load_robot("talos").commands.max_velocity == (0.2, 1.0)


@pytest.mark.parametrize("edit, field", [
    (lambda d: d.update(trial=3), "trial"),
    (lambda d: d["rows"].update(values=[2, 2]), "rows.values"),
    (lambda d: d["rows"].update(key="speed"), "rows.key"),
    (lambda d: d["modes"][0].update(controller="pid"), "modes[0].controller"),
    (lambda d: d["sequence"]["targets"].update(x=[1.0, 0.5]), "sequence.targets"),
    (lambda d: d["paper"]["counts"].update(full=[[1, 2]]), "paper.counts.full"),
    (lambda d: d["scenario"].update(events=[]), "scenario"),
])
def test_bad_grid_files_name_the_field(edit, field):
    data = fig7_data()
    edit(data)
    with pytest.raises(ScenarioError) as exc:
        parse_grid(data, "g.yaml")
    assert any(f.startswith(field) for f, m in exc.value.errors), exc.value.errors


def test_a_cell_the_robot_refuses_is_named(tmp_path):
    data = fig7_data()
    data["rows"]["values"] = [2, 60]                      # 0.6 m/s: above the grid's 0.4 m/s command bound
    data.pop("paper")
    path = tmp_path / "g.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ScenarioError) as exc:
        load_grid(path)
    assert exc.value.errors[0][0].startswith("cell speed=60, mass=0, mode open_loop: events[0].move.speed")
    data["rows"]["values"] = [2]
    data["robot_config"]["joints"]["effort"]["arm_*_4_joint"] = -70.0
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ScenarioError, match=r"robot_config: joints.effort: .*arm_left_4_joint"):
        load_grid(path)
    data["robot_config"]["joints"]["effort"]["arm_*_4_joint"] = 70.0
    data["sequence"]["effector"] = "left_paw"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ScenarioError, match="sequence.effector: unknown effector 'left_paw'"):
        load_grid(path)


# --- targets and scenarios ----------------------------------------------------------------------
def test_targets_are_deterministic_per_seed_and_trial(fig7):
    a, b = far_targets(fig7), far_targets(fig7)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (10, 3) and len({tuple(t) for t in a}) == 10                  # ten distinct targets
    np.testing.assert_array_equal(far_targets(fig7, 3), a[:3])                       # a prefix, whatever the count
    np.testing.assert_array_equal(far_targets(fig7.subset(trials=2)), a[:2])
    other = far_targets(fig7.model_copy(update={"seed": fig7.seed + 1}))
    assert np.abs(other - a).min() > 0
    box = fig7.sequence.targets
    for k, (lo, hi) in enumerate((box.x, box.y, box.z)):
        assert np.all((a[:, k] >= lo) & (a[:, k] <= hi))


def test_every_cell_and_mode_reaches_to_the_same_target(fig7, robot):
    start = effector_start(robot, "left_hand")
    seen = set()
    for run in (Run("open_loop", 2, 0, 4), Run("full", 20, 12, 4), Run("no_torque_limits", 10, 5, 4)):
        scn = build_scenario(fig7, run, robot)
        out, back = scn.events
        seen.add(out.move.position)
        assert scn.stop_at_fall and scn.controller == ("open_loop" if run.mode == "open_loop" else "seiko")
        assert scn.controller_gains.torque_limits == (run.mode != "no_torque_limits")
        assert scn.controller_gains.gain_d == 0.02
        assert scn.model_error.payload.mass == run.column and scn.model_error.payload.effector == "left_hand"
        assert out.move.speed == pytest.approx(run.row / 100, rel=1e-12)               # m/s
        distance = np.linalg.norm(np.subtract(out.move.position, start))
        assert back.at == pytest.approx(1.0 + distance / out.move.speed + 1.0, abs=1e-6)   # s
        np.testing.assert_allclose(back.move.position, start, atol=1e-12)
        assert scn.duration == pytest.approx(back.at + distance / out.move.speed + 2.0, abs=1e-5)
    assert len(seen) == 1


# --- the robot's effort table ---------------------------------------------------------------------
def test_effort_override_is_the_one_table_of_retargeting_controller_and_mujoco(robot):
    i = robot.joint_names.index("arm_left_2_joint")
    assert robot.effort_limit[i] == pytest.approx(22.32)                   # N·m, URDF (talos.toml: no override)
    cfg = copy.deepcopy(robot.raw)
    cfg["joints"]["effort"] = {"torso_*": 200.0, "arm_*_2_joint": 100.0}   # the reference URDF's values
    ref = robot_from_config(cfg)
    assert ref.effort_limit[i] == 100.0
    assert ref.effort_limit[robot.joint_names.index("torso_1_joint")] == 200.0
    assert ref.effort_limit[robot.joint_names.index("leg_left_4_joint")] == 300.0      # not overridden: URDF
    cfg["joints"]["effort"] = {"arm_left_2_joint": 55.5}
    other = robot_from_config(cfg)
    assert other.effort_limit[i] == 55.5 and other.torque_limit[i] == pytest.approx(0.65 * 55.5)   # retargeting
    tau_max = ControlPipeline(other, "seiko").torque_limits.tau_max
    assert tau_max[i] == pytest.approx(0.75 * 55.5)                                                 # controller
    sim = Simulation(other)
    assert sim.model.actuator("arm_left_2_joint").forcerange.tolist() == [-55.5, 55.5]             # MuJoCo
    assert sim.model.actuator("arm_left_1_joint").forcerange.tolist() == [-44.64, 44.64]           # URDF value
    for bad in (0.0, -1.0, float("nan")):
        cfg["joints"]["effort"] = {"arm_left_2_joint": bad}
        with pytest.raises(RobotConfigError, match=r"joints.effort: .*arm_left_2_joint"):
            robot_from_config(cfg)


def test_effort_override_reaches_the_joint_in_mujoco(robot):
    """The override is the torque MuJoCo applies, not only the actuator's range: its URDF import also
    clamps each joint's actuator force at the URDF effort (jnt_actfrcrange). With the elbow at the
    reference's 70 N·m, 12 kg at the wrist (31.5 N·m of gravity on arm_left_4, over the URDF's 17.86)
    is held after 0.3 s: applied = sensor = gravity, the joint bent by τ/K only (measured 31.78 N·m,
    3.2 mrad; before the joint clamp followed the override: 17.86 N·m applied, 70 read, 0.40 rad sag)."""
    cfg = copy.deepcopy(robot.raw)
    cfg["joints"]["effort"] = {"arm_*_3_joint": 70.0, "arm_*_4_joint": 70.0}
    ref = robot_from_config(cfg)
    sim = Simulation(ref, model_error={"payload": {"effector": "left_hand", "mass": 12.0, "at": "wrist"}})
    j = sim.model.joint("arm_left_4_joint")
    assert sim.model.jnt_actfrcrange[j.id].tolist() == [-70.0, 70.0]                    # N·m
    i = ref.joint_names.index("arm_left_4_joint")
    sim.reset(ref.q_default)
    sim.set_joint_commands(ref.q_default[7:])
    sim.step(0.3)
    dof = sim.model.jnt_dofadr[j.id]
    applied, gravity = float(sim.data.qfrc_actuator[dof]), float(sim.data.qfrc_bias[dof])
    assert abs(applied) > robot.effort_limit[i] + 10.0                                  # N·m, past the URDF's 17.86
    assert applied == pytest.approx(float(sim.read_sensors().joint_torques[i]), abs=0.01)   # N·m, sensor = applied
    assert applied == pytest.approx(gravity, abs=1.0)                                   # N·m, held (31.78 vs 31.54)
    sag = float(sim.q_pinocchio()[7 + i] - ref.q_default[7 + i])
    assert sag == pytest.approx(-applied / ref.stiffness[i], abs=5e-4)                  # rad, τ/K (3.2 mrad)


# --- the payload and the stop at a fall (MuJoCo) ---------------------------------------------------
def _feet_force(sim: Simulation, seconds: float) -> float:
    """N, total measured normal force of the soles after ``seconds`` s holding the default posture."""
    sim.set_joint_commands(sim.read_sensors().joint_positions)
    sim.step(seconds)
    r = sim.read_sensors()
    return sum(float(r.wrenches[n][2]) for n in ("left_foot", "right_foot"))


def test_payload_is_unmodelled_mass_at_the_hand_and_zero_is_allowed(robot):
    base = _feet_force(Simulation(robot, model_error={"payload": {"effector": "left_hand", "mass": 0.0}}), 1.0)
    plain = _feet_force(Simulation(robot), 1.0)
    assert base == pytest.approx(plain, abs=1e-6)                         # N: 0 kg changes nothing
    # 2 kg: 4.4 N·m on the 8 N·m wrist at the contact point's 0.222 m lever, so the arm holds still; at
    # 5 kg the wrist saturates, the hand swings and the soles read 40-58 N after 1-3 s (not settled)
    loaded = _feet_force(Simulation(robot, model_error={"payload": {"effector": "left_hand", "mass": 2.0}}), 1.0)
    assert loaded - base == pytest.approx(2.0 * G, abs=0.5)               # N, 19.6 N more on the soles (measured 19.55)


def test_a_run_ends_at_the_fall(fig7, robot):
    """fig7 on the URDF's arm (no robot_config) with 12 kg at the hand's contact point: 2.05 N·m/kg on
    the 6.6 N·m wrist (arm_left_7) and 31.5 N·m on the 17.9 N·m elbow, the arm drops and swings and
    the robot falls; the run stops one control period after the fall."""
    base = {**fig7.scenario, "model_error": {"payload": {"effector": "left_hand", "mass": 0.0, "at": "contact"}}}
    grid = fig7.subset(rows=[20], columns=[12], trials=1).model_copy(update={"robot_config": {}, "scenario": base})
    rec = run_task(grid.model_dump(mode="json"), Run("full", 20.0, 12.0, 0).__dict__,
                   __import__("seiko_teleop.server.grid.results", fromlist=["code_version"]).code_version(), "test")
    assert rec["fell"] and rec["status"] == "fell"
    assert rec["sim_time_s"] < rec["duration_s"] - 1.0                                    # s, stopped early
    assert rec["sim_time_s"] == pytest.approx(rec["fall_time_s"], abs=2 * robot.dt + 1e-9)
    assert rec["saturated_s"].get("arm_left_7_joint", 0.0) > 0.1                          # s at |τ| ≥ 0.98 effort
    scn = parse_scenario({"name": "stand", "duration": 0.5, "controller": "seiko", "stop_at_fall": True})
    assert ScenarioRunner(scn, robot=robot).run()["sim_time_s"] == pytest.approx(0.5)     # no fall: full length


def test_fig7_robot_holds_12_kg_at_the_wrist_under_full_control(fig7):
    """The first 1.5 s of fig7's 12 kg cell (full control; the reach starts at 1.0 s): the reference's
    arm holds the unmodelled 12 kg, the hand stays where the retargeting puts it and the soles' CoP
    inside them. Measured: arm torque ratio ≤ 0.461 (arm_left_4, 31.8 of 70 N·m), hand ≤ 7.7 mm from
    its desired position, CoP ≤ 0.053 m from the sole centre. On the URDF's arm the elbow (17.9 N·m)
    gave way at once: the hand fell 0.27 m in 0.4 s and the CoP of both soles swung to their edges
    (±0.10 m) until the fall."""
    ref = fig7.load_robot()
    scn = build_scenario(fig7, Run("full", 2.0, 12.0, 0), ref)
    runner = ScenarioRunner(scn, robot=ref)
    sim = runner.plant.sim
    hand = sim.model.site(sim.sim_model.effectors["left_hand"].site).id
    arm = np.array([i for i, j in enumerate(ref.joint_names) if j.startswith("arm_left")])
    peak = {"ratio": 0.0, "hand_m": 0.0, "cop_m": 0.0}

    def probe(r):
        if r.tick < 100:                 # the first 0.2 s: the servos take up the load
            return
        m = r.plant.measurement
        peak["ratio"] = max(peak["ratio"], float(np.max(np.abs(m.joint_torques[arm]) / ref.effort_limit[arm])))
        err = sim.data.site_xpos[hand] - r.retargeter.effector_pose("left_hand").translation
        peak["hand_m"] = max(peak["hand_m"], float(np.linalg.norm(err)))
        for foot in ("left_foot", "right_foot"):
            w = m.wrenches[foot]
            peak["cop_m"] = max(peak["cop_m"], float(np.hypot(w[4], w[3]) / w[2]))

    out = runner.run(duration=1.5, on_tick=probe)
    assert not out["fell"]
    assert peak["ratio"] < 0.5                        # measured 0.461 (arm_left_4)
    assert peak["hand_m"] < 0.01                      # m, measured 0.0077
    assert peak["cop_m"] < 0.06                       # m, measured 0.053 (the URDF's arm: 0.10, the edge)


def test_the_docs_fig7_section_is_what_the_kept_results_file_gives():
    """docs/paper_results.md and docs/benchmarks.md carry the report of docs/figures/fig7.results.jsonl
    verbatim (`seiko grid report`), and fig7.counts.json its counts: the docs cannot drift from the runs."""
    import json
    from pathlib import Path

    from seiko_teleop.server.grid.report import markdown, report_records
    from seiko_teleop.server.grid.results import cell_counts, read_results

    docs = Path(__file__).parents[1] / "docs"
    grid = load_grid("fig7")
    records = report_records(grid, read_results(docs / "figures" / "fig7.results.jsonl"))
    assert len(records) >= 609 and {r["code_version"] for r in records} == {"bcac3f2e6b18"}
    text = markdown(grid, records).strip()
    for page in ("paper_results.md", "benchmarks.md"):
        assert text in (docs / page).read_text(encoding="utf-8"), page
    counts = json.loads((docs / "figures" / "fig7.counts.json").read_text(encoding="utf-8"))
    for mode in grid.modes:
        got = dict(zip(("successes", "finished", "errors"), cell_counts(records, grid, mode.name)))
        assert json.loads(json.dumps(got)) == counts[mode.name], mode.name
