name: g1_torso_push_down
description: >
  G1, SEIKO Controller, double support: the paper's 200 N downward torso push (Fig. S2, Talos
  93 kg) scaled by the weight ratio (327 N / 915 N ≈ 0.36): 72 N down on the torso from 1 s to 3 s,
  then released. Expected: absorbed without a fall; while it acts the soles carry the weight plus
  72 N (measured 387.1 N = 315.1 + 72.0), the base sinks < 2 mm; after it the weight again. At the
  published gains (g1.toml) the CoM went 9 cm backward under the push and G1 fell at 4.05 s.
robot: g1
duration: 4.5
controller: seiko
initial: {contacts: [left_foot, right_foot]}
events:
  - {at: 1.0, disturbance: {body: torso, force: [0.0, 0.0, -72.0], duration: 2.0}}
