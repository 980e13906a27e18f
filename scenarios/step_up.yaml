name: step_up
description: >
  Stairs (paper video; seiko-papers.md §6C item 17): a hand-supported 15 cm step-up with both feet,
  SEIKO Controller. A 15 cm step (box, x 0.15–0.60 m, top at z = 0.15 m) is in front of the robot;
  the right hand rests on a rail beside it (box along x at y = -0.40 m, top at 0.869 m, the bottom
  of the 3 cm hand sphere; gripper pointing down so the vertical force passes through the wrist,
  arm joints as in contact_switch), normal [0, 0, 1], enabled and loaded from the start. Right
  foot: disabled at 1 s (unloaded at 60 N/s, removed ≈ 7.7 s), lifted 20 cm at 8 s, moved 30 cm
  forward at 10.8 s, lowered 5 cm onto the step at 14.5 s, re-enabled at 17 s (its load ramps up to
  ≈ 245 N). Weight shift: the left foot is disabled at 21.5 s, its ≈ 590 N go to the right foot on
  the step (removed ≈ 32 s); it is lifted 20 cm at 32 s, moved 30 cm forward at 34.8 s, lowered onto
  the step at 38.5 s and re-enabled at 41 s. Expected: no fall; both soles end on the step at
  x ≈ 0.30 m, z = 0.15 m, the base ≈ 12 cm higher (1.05 → ≈ 1.18 m); at the end the right foot
  carries ≈ 640 N and the re-enabled left foot ≈ 200 N (ramping up), both measured. The hand stays
  on the rail (50–95 N) until the left foot leaves the floor; while the body rises on the step the
  measured hand force drops to 0 for ≈ 1.5 s and comes back to ≈ 15 N (desired ≈ 20 N).
robot: talos
duration: 45.0
controller: seiko
world:
  - {type: box, size: [0.45, 0.60, 0.15], position: [0.375, 0.0, 0.075], friction: 0.8}      # the step
  - {type: box, size: [1.20, 0.10, 0.8694], position: [0.40, -0.40, 0.4347], friction: 0.8}  # the rail
initial:
  contacts: [left_foot, right_foot, right_hand]
  normals: {right_hand: [0.0, 0.0, 1.0]}
  joints: {arm_right_1_joint: 0.577, arm_right_2_joint: -1.273, arm_right_3_joint: 0.738,
           arm_right_4_joint: -1.324, arm_right_5_joint: -0.193, arm_right_6_joint: 0.763,
           arm_right_7_joint: 0.262}
events:
  - {at: 1.0, contact: {effector: right_foot, enabled: false}}
  - {at: 8.0, move: {effector: right_foot, delta: [0.0, 0.0, 0.20], speed: 0.1}}
  - {at: 10.8, move: {effector: right_foot, delta: [0.30, 0.0, 0.0], speed: 0.1}}
  - {at: 14.5, move: {effector: right_foot, delta: [0.0, 0.0, -0.05], speed: 0.03}}
  - {at: 17.0, contact: {effector: right_foot, enabled: true}}
  - {at: 21.5, contact: {effector: left_foot, enabled: false}}
  - {at: 32.0, move: {effector: left_foot, delta: [0.0, 0.0, 0.20], speed: 0.1}}
  - {at: 34.8, move: {effector: left_foot, delta: [0.30, 0.0, 0.0], speed: 0.1}}
  - {at: 38.5, move: {effector: left_foot, delta: [0.0, 0.0, -0.05], speed: 0.03}}
  - {at: 41.0, contact: {effector: left_foot, enabled: true}}
