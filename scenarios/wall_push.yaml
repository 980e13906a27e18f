name: wall_push
description: >
  Paper Fig. 3 (push on a wall). Double support; the left hand is moved 2.3 cm forward onto a
  vertical wall in front (surface x = 0.44 m, normal [-1, 0, 0]), 1 cm past first touch (an
  operator's preload), its point contact is enabled and pushing mode commands the normal force
  40 → 50 → 75 → 27 N at 10 N/s (75 N held ≈ 11.5 s). The retargeting leans the body forward and
  asks for opposing sagittal foot forces (left foot ≈ 44 N at 75 N). Expected: with the SEIKO
  Controller the hand force is within ~3 N of 75 N (paper 3–7 N) and the left-foot sagittal force
  tracks; open loop (retargeted joints straight to the servos) keeps roughly the preload, an error
  of tens of newtons at 75 N (paper ~30–40 N). Neither falls.
robot: talos
duration: 37.0
controller: seiko
world:
  # the wall surface is the plane x = 0.44 m; the hand's 3 cm contact sphere first touches it when
  # the contact point is at x = 0.41 m (the default posture has it at x = 0.397 m)
  - {type: wall, position: [0.44, 0.353, 1.0], normal: [-1.0, 0.0, 0.0], size: [1.0, 1.0]}
initial: {contacts: [left_foot, right_foot]}
events:
  # 1 cm past first touch: open loop this preload holds ≈ 40 N, the paper's starting force
  - {at: 0.5, move: {effector: left_hand, position: [0.42, 0.353, 0.977], speed: 0.02}}
  - {at: 4.0, contact: {effector: left_hand, enabled: true, normal: [-1.0, 0.0, 0.0]}}
  - {at: 4.5, push: {effector: left_hand, normal_force: 40.0}}     # reached ≈ 7.7 s
  - {at: 10.0, push: {effector: left_hand, normal_force: 50.0}}    # reached ≈ 11 s
  - {at: 14.0, push: {effector: left_hand, normal_force: 75.0}}    # reached ≈ 16.5 s
  - {at: 28.0, push: {effector: left_hand, normal_force: 27.0}}    # reached ≈ 32.8 s
