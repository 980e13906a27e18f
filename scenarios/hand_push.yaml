name: hand_push
description: >
  Move the left hand forward onto a wall at x = 0.6 m, make contact (normal [-1, 0, 0]) and push
  with 40, 50, 75 then 27 N while standing in double support.
robot: talos
duration: 40.0
controller: kinematic
world:
  # the wall surface is the plane x = 0.6 m; its normal points toward the robot
  - {type: wall, position: [0.6, 0.35, 1.0], normal: [-1.0, 0.0, 0.0], size: [1.0, 1.0]}
initial: {contacts: [left_foot, right_foot]}
events:
  # contact point 3 cm (the hand's contact sphere radius) in front of the wall surface
  - {at: 1.0, move: {effector: left_hand, position: [0.57, 0.35, 1.0], speed: 0.05}}
  - {at: 6.0, contact: {effector: left_hand, enabled: true, normal: [-1.0, 0.0, 0.0]}}
  - {at: 7.0, push: {effector: left_hand, normal_force: 40.0}}
  - {at: 14.0, push: {effector: left_hand, normal_force: 50.0}}
  - {at: 20.0, push: {effector: left_hand, normal_force: 75.0}}
  - {at: 28.0, push: {effector: left_hand, normal_force: 27.0}}
