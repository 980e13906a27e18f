name: g1_wall_push
description: >
  G1, Talos's wall_push (paper Fig. 3) scaled by the weight ratio (≈ 0.36): double support, the left
  hand moved forward onto a vertical wall (surface x = 0.25 m, normal [-1, 0, 0]) 1 cm past first
  touch, its point contact enabled, then pushing mode commands 10 → 20 → 8 N at 4 N/s.
robot: g1
duration: 18.0
controller: seiko
world:
  - {type: wall, position: [0.25, 0.22, 0.8], normal: [-1.0, 0.0, 0.0], size: [1.0, 1.0]}
initial: {contacts: [left_foot, right_foot]}
events:
  # the 3 cm contact sphere touches the wall at x = 0.22 m: 1 cm past it
  - {at: 0.5, move: {effector: left_hand, position: [0.23, 0.22, 0.8], speed: 0.08}}
  - {at: 5.0, contact: {effector: left_hand, enabled: true, normal: [-1.0, 0.0, 0.0]}}
  - {at: 5.5, push: {effector: left_hand, normal_force: 10.0}}
  - {at: 9.0, push: {effector: left_hand, normal_force: 20.0}}
  - {at: 14.0, push: {effector: left_hand, normal_force: 8.0}}
