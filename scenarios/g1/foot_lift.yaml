name: g1_foot_lift
description: >
  G1, retargeting only: from double support, unload the right foot (its force ramps down at the
  30 N/s rate limit, slower in the 2 s start-up ramp: ≈ 160 N by ≈ 6.5 s), lift it 5 cm, hold it,
  put it back down and re-enable the contact. With --controller seiko (MuJoCo) the measured force
  follows the ramp within ≈ 8 N, G1 holds on the left foot with the right sole 4.8-5.2 cm up, puts it
  back and reloads it (it fell backward at 8.6 s at the published gains: g1.toml, [joints.stiffness]).
robot: g1
duration: 15.0
controller: kinematic
initial: {contacts: [left_foot, right_foot]}
events:
  - {at: 0.5, contact: {effector: right_foot, enabled: false}}            # DISABLING until ≈ 6.5 s
  - {at: 7.5, move: {effector: right_foot, delta: [0.0, 0.0, 0.05], speed: 0.05}}
  - {at: 10.0, move: {effector: right_foot, delta: [0.0, 0.0, -0.05], speed: 0.05}}
  - {at: 12.5, contact: {effector: right_foot, enabled: true}}
