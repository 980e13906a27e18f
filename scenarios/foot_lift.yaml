name: foot_lift
description: >
  From double support, unload the right foot (its force ramps down at 60 N/s, ~440 N in ~7.5 s),
  lift it 10 cm, hold it, put it back down and re-enable the contact.
robot: talos
duration: 25.0
controller: kinematic
world: []
initial: {contacts: [left_foot, right_foot]}
events:
  - {at: 1.0, contact: {effector: right_foot, enabled: false}}            # DISABLING until ~8.4 s
  - {at: 9.5, move: {effector: right_foot, delta: [0.0, 0.0, 0.10], speed: 0.05}}
  - {at: 15.0, move: {effector: right_foot, delta: [0.0, 0.0, -0.10], speed: 0.05}}
  - {at: 19.0, contact: {effector: right_foot, enabled: true}}
