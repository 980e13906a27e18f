name: g1_torso_push
description: >
  G1, SEIKO Controller, double support: Talos's pushes scaled by the weight ratio (327 N / 915 N ≈ 0.36):
  a 22 N forward push on the torso for 0.15 s (Talos's torso_pushes: 60 N), then 70 N down on the
  torso for 2 s (hand_support_disturbance: 200 N). Expected: absorbed without a fall; while pushed
  down the soles carry ≈ 70 N more.
robot: g1
duration: 9.0
controller: seiko
initial: {contacts: [left_foot, right_foot]}
events:
  - {at: 2.5, disturbance: {body: torso, force: [22, 0, 0], duration: 0.15}}
  - {at: 5.0, disturbance: {body: torso, force: [0, 0, -70], duration: 2.0}}
