"""The ``seiko`` command line (server/cli.py), through the installed console script and in-process."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import SUBPROCESS_HANG_S

from seiko_teleop.server.cli import main

SEIKO = shutil.which("seiko", path=str(Path(sys.executable).parent)) or shutil.which("seiko")
METRIC_KEYS = {"scenario", "controller", "sim_time_s", "wall_time_s", "realtime_factor", "timing_ms", "contacts",
               "fell", "solver_failures", "rejected_commands"}


def seiko(*args, timeout=SUBPROCESS_HANG_S):
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}   # the CLI sets it itself
    return subprocess.run([SEIKO, *map(str, args)], capture_output=True, text=True, timeout=timeout, env=env)


@pytest.fixture
def broken(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("name: broken\nduration: 5\nevents:\n"
                    "  - {at: 1, move: {effector: left_hand, delta: [0, 0, 0.1]}}\n"
                    "  - {at: 2, push: {effector: left_hand, normal_force: -40, rate: 3}}\n")
    return path


def test_console_script_is_installed():
    assert SEIKO is not None and Path(SEIKO).exists()


def test_run_writes_the_recording_and_the_metrics(tmp_path):
    rrd, out = tmp_path / "run.rrd", tmp_path / "sub" / "metrics.json"
    proc = seiko("scenario", "run", "hand_push", "--controller", "kinematic", "--duration", "1.5",
                 "--record", rrd, "--metrics", out)
    assert proc.returncode == 0, proc.stderr
    assert rrd.stat().st_size > 1_000_000                           # meshes + 750 ticks of series
    m = json.loads(out.read_text())
    assert METRIC_KEYS <= set(m) and m["realtime_factor"] > 0 and m["sim_time_s"] == pytest.approx(1.5)
    assert m["scenario"] == "hand_push" and m["controller"] == "kinematic" and m["solver_failures"] == 0
    assert set(m["timing_ms"]["retargeting"]) >= {"median", "p99", "max"}
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("scenario hand_push (kinematic): sim 1.500 s, wall") and "RTF" in lines[0]
    assert lines[1].startswith("retargeting: median") and "p99" in lines[1]
    assert any(line.strip().startswith("left_foot") and "force [" in line for line in lines)
    assert f"recording: {rrd}" in lines and f"metrics:   {out}" in lines


def test_run_by_path_without_recording(tmp_path):
    proc = seiko("scenario", "run", Path(__file__).parents[1] / "scenarios" / "left_hand_reach.yaml",
                 "--duration", "0.2")
    assert proc.returncode == 0, proc.stderr
    assert "scenario left_hand_reach (kinematic): sim 0.200 s" in proc.stdout


def test_validate_a_broken_file_exits_2_naming_the_fields(broken):
    proc = seiko("scenario", "validate", broken)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert lines == [f"seiko: {broken}: events[1].push.normal_force: Input should be greater than or equal to 0, "
                     f"got -40", f"seiko: {broken}: events[1].push.rate: unknown key"]


def test_run_on_a_broken_file_exits_2(broken):
    proc = seiko("scenario", "run", broken)
    assert proc.returncode == 2 and "events[1].push.rate: unknown key" in proc.stderr and "Traceback" not in proc.stderr


def test_validate_a_shipped_scenario():
    proc = seiko("scenario", "validate", "foot_lift")
    assert proc.returncode == 0 and "foot_lift.yaml: ok (foot_lift, 25.0 s, 4 events, controller kinematic)" in \
        proc.stdout


def test_list_shows_names_and_descriptions():
    proc = seiko("scenario", "list")
    assert proc.returncode == 0
    rows = {line.split()[0]: line for line in proc.stdout.splitlines()}
    assert set(rows) >= {"foot_lift", "hand_push", "left_hand_reach"}
    assert "wall at x = 0.6 m" in rows["hand_push"] and "10 cm" in rows["foot_lift"]


# --- in-process: exit codes and messages ---------------------------------------------------------------
def test_semantic_errors_are_one_line_each(tmp_path, capsys):
    path = tmp_path / "late.yaml"
    path.write_text("name: late\nduration: 2\nevents:\n"
                    "  - {at: 3, move: {effector: lefthand, delta: [0, 0, 0.1]}}\n"
                    "  - {at: 1, push: {effector: right_hand, normal_force: 20}}\n")
    assert main(["scenario", "validate", str(path)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == [f"seiko: {path}: events[1].push.effector: right_hand is not an enabled contact at t = 1.0 s "
                   "(enable it first)",
                   f"seiko: {path}: events[0].at: 3.0 s is after the end of the scenario (duration 2.0 s)",
                   f"seiko: {path}: events[0].move.effector: unknown effector 'lefthand'; known: left_foot, "
                   "right_foot, left_hand, right_hand"]


def test_bad_yaml_exits_2(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text("name: [x\n")
    assert main(["scenario", "validate", str(path)]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"seiko: {path}: line 2, column 1: invalid YAML")


def test_unknown_controller_exits_2(capsys):
    assert main(["scenario", "run", "hand_push", "--controller", "pid", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "pid" in err and "Traceback" not in err


def test_usage_errors_exit_2(capsys):
    assert main(["scenario", "run", "no_such_scenario"]) == 2
    assert "no scenario file or shipped scenario 'no_such_scenario'" in capsys.readouterr().err
    assert main(["scenario", "run", "hand_push", "--duration", "-1"]) == 2
    assert "--duration: must be a finite number > 0 s" in capsys.readouterr().err
    assert main(["scenario", "run", "hand_push", "--controller", "mpc"]) == 2
    assert main([]) == 2
    assert main(["--help"]) == 0


def test_runtime_refusals_are_printed(tmp_path, capsys):
    path = tmp_path / "both_feet.yaml"
    path.write_text("name: both_feet\nduration: 0.5\nevents:\n"
                    "  - {at: 0.1, contact: {effector: left_foot, enabled: false}}\n"
                    "  - {at: 0.2, contact: {effector: right_foot, enabled: false}}\n")
    out = tmp_path / "m.json"
    assert main(["scenario", "run", str(path), "--metrics", str(out)]) == 0
    text = capsys.readouterr().out
    assert "rejected commands: 1" in text and "rejected at 0.200 s, events[1]: contact.enabled: refused" in text
    assert json.loads(out.read_text())["rejected_commands"][0]["event"] == 1


def test_validate_reports_bad_initial_values_and_angular_speeds(tmp_path, capsys):
    path = tmp_path / "initial.yaml"
    path.write_text("name: initial\nduration: 5\n"
                    "initial:\n  contacts: [left_foot, right_foot, left_hand]\n"
                    "  normals: {left_hand: [0, 0, 0]}\n"
                    "  joints: {arm_right_4_joint: '-0.5', torso_1_joint: true}\n")
    assert main(["scenario", "validate", str(path)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"seiko: {path}: initial.normals.left_hand: a normal of zero length",
        f"seiko: {path}: initial.joints.arm_right_4_joint: Input should be a valid number, got '-0.5'",
        f"seiko: {path}: initial.joints.torso_1_joint: Input should be a valid number, got True"]
    path.write_text("name: initial\nduration: 5\n"
                    "initial: {joints: {arm_right_4: -0.5, arm_right_4_joint: 0.5}}\n"
                    "events:\n  - {at: 1, move: {effector: left_hand, delta: [0, 0, 0.1], angular_speed: 50}}\n"
                    "  - {at: 1, velocity: {effector: right_hand, linear: [0, 0, 0], angular: [0, 0, 2],"
                    " duration: 1}}\n")
    assert main(["scenario", "validate", str(path)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"seiko: {path}: initial.joints.arm_right_4: unknown joint 'arm_right_4'; did you mean 'arm_right_4_joint'?",
        f"seiko: {path}: initial.joints.arm_right_4_joint: 0.5 rad is outside arm_right_4_joint's limits "
        "[-2.094, -0.262] rad",
        f"seiko: {path}: events[0].move.angular_speed: 50.0 rad/s is above the limit 1.0 rad/s",
        f"seiko: {path}: events[1].velocity.angular: 2.0 rad/s is above the limit 1.0 rad/s"]


def test_controller_option_replaces_the_files_controller_events(tmp_path, capsys, monkeypatch):
    """inconsistent_reference starts open loop and switches to seiko at 6 s; ``--controller admittance``
    keeps the open-loop start and switches to admittance instead: seiko never runs."""
    from seiko_teleop.server.pipeline import Pipeline

    switched = []
    switch = Pipeline.switch
    monkeypatch.setattr(Pipeline, "switch", lambda self, mode: (switched.append(mode), switch(self, mode))[1])
    out = tmp_path / "m.json"
    assert main(["scenario", "run", "inconsistent_reference", "--controller", "admittance", "--duration", "6.2",
                 "--metrics", str(out)]) == 0
    m = json.loads(out.read_text())
    assert switched == ["admittance"]
    assert m["controller"] == "open_loop" and m["rejected_commands"] == [] and m["events_applied"] == 2
    assert m["controller_final"] == "admittance"
    assert m["sim_time_s"] == pytest.approx(6.2) and not m["fell"]
    text = capsys.readouterr().out
    assert text.startswith("scenario inconsistent_reference (open_loop): sim 6.200 s")
    assert "controller switches: admittance at 6.000 s" in text.splitlines()


def test_kinematic_controller_option_runs_a_switching_scenario_without_physics(tmp_path, capsys):
    out = tmp_path / "m.json"
    assert main(["scenario", "run", "inconsistent_reference", "--controller", "kinematic", "--duration", "6.2",
                 "--metrics", str(out)]) == 0
    m = json.loads(out.read_text())
    assert m["controller"] == "kinematic" and m["rejected_commands"] == [] and m["fall_time_s"] is None
    assert m["contacts"]["left_foot"]["final_desired_force"][2] == pytest.approx(416.0)    # the override
    assert "scenario inconsistent_reference (kinematic): sim 6.200 s" in capsys.readouterr().out


def test_robot_option_runs_a_scenario_on_another_robot(tmp_path, capsys):
    """``--robot`` replaces the file's ``robot:`` before validation: Talos's foot_lift runs on G1
    (kinematic, 0.3 s, no solver failure); an unknown robot is refused naming the field."""
    out = tmp_path / "m.json"
    assert main(["scenario", "run", "foot_lift", "--robot", "g1", "--controller", "kinematic", "--duration", "0.3",
                 "--no-meshes", "--metrics", str(out)]) == 0
    metrics = json.loads(out.read_text())
    assert metrics["sim_time_s"] == pytest.approx(0.3) and metrics["solver_failures"] == 0
    assert main(["scenario", "run", "foot_lift", "--robot", "no_such_robot", "--duration", "0.1"]) == 2
    assert "robot: unknown robot 'no_such_robot'" in capsys.readouterr().err
