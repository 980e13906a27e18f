name: left_hand_reach
description: >
  Reach forward and down with the left hand far beyond what the robot can do (target
  [1.2, 0.3, 0.6] m at 0.1 m/s) from double support; the retargeting saturates and keeps the
  robot balanced.
robot: talos
duration: 12.0
controller: kinematic
world: []
initial: {contacts: [left_foot, right_foot]}
events:
  - {at: 1.0, move: {effector: left_hand, position: [1.2, 0.3, 0.6], speed: 0.1}}
