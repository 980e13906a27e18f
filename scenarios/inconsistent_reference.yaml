name: inconsistent_reference
description: >
  Paper Fig. S1. Double support with the pelvis shifted toward the right foot (hip and ankle rolls of
  0.1 rad), so the retargeting's desired split is ≈310/576 N (left/right) and the open-loop robot
  measures ≈370/485 N. At 1 s the desired forces are overridden to an equal split (416/416 N, the
  model's weight above the soles) while the posture is kept; the controller starts at 6 s. SEIKO
  reaches the equal split within 5 % in a few seconds by moving the CoM; the effector-admittance
  baseline only redistributes inside the contact null space: it reaches the equal normal split by
  raising the loaded foot, so the ankles carry the CoM's moment, the roll torques leave their
  targets, and it tips over onto one foot (≈ 11 s after it starts).
robot: talos
duration: 20.0
controller: open_loop
initial:
  contacts: [left_foot, right_foot]
  joints: {leg_left_2_joint: 0.1, leg_right_2_joint: 0.1, leg_left_6_joint: -0.1, leg_right_6_joint: -0.1}
events:
  - {at: 1.0, override_force: {left_foot: [0, 0, 416], right_foot: [0, 0, 416]}}
  - {at: 6.0, controller: {mode: seiko}}
