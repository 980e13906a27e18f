name: fig7
description: >
  Paper Fig. 7, the robustness grid: left-hand reaching sequences from double support to a distant
  target and back, per cell of hand speed × extra hand mass (an unmodelled payload at the hand's
  contact point), 10 sequences per cell (the same 10 seeded targets in every cell and mode), in three
  modes. Success = no fall. Kd = 0.02 as the paper used after Fig. 5.
seed: 7
trials: 10
# The paper's rows: 2, 10, 20, 30 and 40 cm/s. Talos's command filter is bounded at the reference's
# 0.2 m/s (talos.toml [commands] max_velocity, seiko-reference-implementation.md: bang-bang 0.2 m/s,
# 2 m/s²), which would hold the 30 and 40 cm/s rows to 20 cm/s; the paper ran them, so its grid's
# commands were not held to that bound. This grid raises the bound to 0.4 m/s for its own runs
# (robot_config below; Talos's default is unchanged). The joint-rate limits still bound what the hand
# reaches: each run records the hand speed achieved, and the report prints it per row.
rows: {name: speed, label: hand speed, key: sequence.speed, unit: cm/s, scale: 0.01, values: [2, 10, 20, 30, 40]}
columns: {name: mass, label: extra hand mass, key: scenario.model_error.payload.mass, unit: kg, scale: 1.0,
          values: [0, 2, 5, 10, 12]}
modes:
  - {name: open_loop, label: "No control (retargeting only)", controller: open_loop}
  - {name: no_torque_limits, label: "Control without torque limits ((11i), (12) off)", controller: seiko,
     torque_limits: false}
  - {name: full, label: "Full control", controller: seiko}
sequence:
  effector: left_hand
  start: 1.0            # s, double support at rest before the move
  hold: 1.0             # s at the target (or at the reach limit) before the return
  settle: 2.0           # s after the return
  # far targets, world frame (m): the hand starts at [0.40, 0.35, 0.98]; the retargeting's reach ends
  # near x = 0.85-1.0 m at these heights, so most targets are at or past the edge of the reach
  targets: {x: [0.80, 0.95], y: [0.25, 0.55], z: [0.70, 1.00]}
scenario:
  robot: talos
  initial: {contacts: [left_foot, right_foot]}
  controller_gains: {gain_d: 0.02}        # Kd after Fig. 5 (paper)
  # The extra hand mass hangs at the wrist (the last arm joint's origin), unmodelled. The paper's
  # Talos has 8 N·m wrist joints (arm 6 and 7): 12 kg at the hand's contact point, 0.222 m further,
  # needs 26 N·m there and the wrist folds at once (measured: arm_left_7 at its effort from 0.1 s);
  # its full control held 12 kg 10/10 at 2 cm/s, so its mass sat on the wrist, where the shoulder
  # and elbow carry it.
  model_error: {payload: {effector: left_hand, mass: 0.0, at: wrist}}
# The paper's robot (the reference's talos_stump.urdf, seiko-reference-implementation.md §6.5): arm
# 100/100/70/70/20/8/8 N·m, torso 200 N·m, where example-robot-data's talos_reduced has 44.6/22.3/
# 17.9/17.9/3/6.6/6.6 and 78: with those the 17.9 N·m elbow cannot hold 10 kg (31.5 N·m of gravity on
# arm_left_4 at the start posture with 12 kg), the arm drops and swings and the robot rocks on its
# sole edges (CoP at ±0.10 m) until it falls. Used by the retargeting, the controller and MuJoCo.
robot_config:
  commands: {max_velocity: [0.4, 1.0]}   # m/s, rad/s: the 40 cm/s row (see the rows' comment)
  joints:
    effort: {"torso_*": 200.0, "arm_*_1_joint": 100.0, "arm_*_2_joint": 100.0, "arm_*_3_joint": 70.0,
             "arm_*_4_joint": 70.0, "arm_*_5_joint": 20.0, "arm_*_6_joint": 8.0, "arm_*_7_joint": 8.0}
paper:
  source: Rouxel et al., RA-L 2024, Fig. 7 (counts of falls avoided out of 10)
  trials: 10
  counts:
    # rows 2, 10, 20, 30, 40 cm/s; columns 0, 2, 5, 10, 12 kg (seiko-papers.md, Fig. 7 grid)
    open_loop: [[4, 1, 1, 0, 0], [5, 1, 0, 0, 0], [5, 1, 0, 0, 0], [5, 1, 0, 0, 0], [5, 1, 0, 0, 0]]
    no_torque_limits: [[9, 8, 7, 6, 6], [9, 8, 7, 5, 3], [9, 8, 4, 1, 1], [9, 8, 5, 1, 0], [9, 8, 4, 0, 0]]
    full: [[10, 10, 10, 10, 10], [10, 10, 10, 8, 6], [10, 10, 7, 4, 3], [10, 9, 7, 2, 0], [9, 9, 6, 1, 0]]
