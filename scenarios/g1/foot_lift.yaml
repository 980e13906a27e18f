name: g1_foot_lift
description: >
  G1, SEIKO Controller: from double support, unload the right foot (its force ramps down at the
  30 N/s rate limit, ≈ 160 N in ≈ 5.5 s), lift it 5 cm, hold it, put it back down and re-enable the
  contact. Expected: the measured right-foot force follows the ramp, the foot leaves the floor, no fall.
robot: g1
duration: 15.0
controller: seiko
initial: {contacts: [left_foot, right_foot]}
events:
  - {at: 0.5, contact: {effector: right_foot, enabled: false}}            # DISABLING until ≈ 6.5 s
  - {at: 7.5, move: {effector: right_foot, delta: [0.0, 0.0, 0.05], speed: 0.05}}
  - {at: 10.0, move: {effector: right_foot, delta: [0.0, 0.0, -0.05], speed: 0.05}}
  - {at: 12.5, contact: {effector: right_foot, enabled: true}}
