name: g1_left_hand_reach
description: >
  G1: reach forward and down with the left hand far beyond what the robot can do (target
  [0.9, 0.25, 0.45] m at 0.1 m/s: Talos's left_hand_reach target scaled by the base heights, 0.78/1.05)
  from double support; the retargeting saturates and keeps the robot balanced.
robot: g1
duration: 10.0
controller: kinematic
initial: {contacts: [left_foot, right_foot]}
events:
  - {at: 1.0, move: {effector: left_hand, position: [0.9, 0.25, 0.45], speed: 0.1}}
