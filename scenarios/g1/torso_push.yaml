name: g1_torso_push
description: >
  G1, SEIKO Controller, double support: Talos's forward torso push (torso_pushes: 60 N for 0.15 s)
  scaled by the weight ratio (327 N / 915 N ≈ 0.36): 22 N for 0.15 s at 2.5 s and again at 4.5 s.
  Expected: absorbed without a fall, the CoM back within ≈ 1 cm of where it stood (at the published
  gains it stayed ≈ 7 cm forward: a nearly neutral stance, g1.toml). The 200 N-class downward push:
  g1/torso_push_down.
robot: g1
duration: 6.5
controller: seiko
initial: {contacts: [left_foot, right_foot]}
events:
  - {at: 2.5, disturbance: {body: torso, force: [22, 0, 0], duration: 0.15}}
  - {at: 4.5, disturbance: {body: torso, force: [22, 0, 0], duration: 0.15}}
