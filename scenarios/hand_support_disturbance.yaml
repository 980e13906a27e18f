name: hand_support_disturbance
description: >
  Paper Fig. S2 (hand contact with a large model error). Double support; the right hand is put on
  a board inclined 20° toward the robot (normal [0, 0.342, 0.940]) at knee height, its point
  contact enabled and pushed to 40 N along the board's normal. At 16 s an unmodelled 200 N pushes
  the torso down until the end. Expected: without the load both the SEIKO Controller and the
  effector-admittance baseline hold the hand near 40 N; under the load SEIKO returns to within 3 N
  of the target within 10 s, the baseline keeps an error above 10 N (paper 15–25 N).
robot: talos
duration: 34.0
controller: seiko
world:
  - {type: box, size: [0.4, 0.4, 0.04], position: [0.25, -0.4005, 0.6436], rpy: [-0.3490659, 0.0, 0.0], friction: 0.8}
initial:
  contacts: [left_foot, right_foot]
  joints: {arm_right_1_joint: 0.2317, arm_right_2_joint: -0.3326, arm_right_3_joint: 0.5206, arm_right_4_joint: -0.6872,
           arm_right_5_joint: -0.4971, arm_right_6_joint: -0.2941, arm_right_7_joint: 0.4029}
events:
  - {at: 0.5, move: {effector: right_hand, position: [0.25, -0.3827, 0.6925], speed: 0.02}}
  - {at: 3.0, contact: {effector: right_hand, enabled: true, normal: [0.0, 0.34202, 0.93969]}}
  - {at: 3.5, push: {effector: right_hand, normal_force: 40.0}}
  - {at: 16.0, disturbance: {body: torso, force: [0.0, 0.0, -200.0], duration: 30.0}}
