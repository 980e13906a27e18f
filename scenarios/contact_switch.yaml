name: contact_switch
description: >
  Paper Fig. 4 (contact switch). Triple support: both feet plus the right hand resting on a table
  beside the robot, gripper pointing down (initial arm joints below) so that the vertical contact
  force passes through the 6.6 N·m wrist; hand contact point [0.400, -0.400, 0.899] m, table top
  at 0.869 m (the bottom of the 3 cm hand sphere), normal [0, 0, 1]. At 1 s the right foot is
  disabled: its desired normal force ramps down at 60 N/s to 0 (removed near 8.3 s); at 10 s it
  is lifted 10 cm (0.05 m/s), at 14 s put back down, and at 18 s re-enabled (its load ramps up
  again at 60 N/s). Expected: with `seiko` the measured right-foot force follows the ramp (RMS
  error of a few tens of N at most) with no step at lift-off; with `open_loop` it stays high while
  the desired force ramps down and drops by a few hundred newtons at lift-off (the paper: ~300 N).
  The robot stays up in both modes.
robot: talos
duration: 26.0
controller: seiko
world:
  - {type: box, size: [0.30, 0.30, 0.8694], position: [0.40, -0.40, 0.4347], friction: 0.8}
initial:
  contacts: [left_foot, right_foot, right_hand]
  normals: {right_hand: [0.0, 0.0, 1.0]}
  # gripper axis vertical (hand frame z = [0, 0, 1]): found by IK from the default arm posture
  joints: {arm_right_1_joint: 0.577, arm_right_2_joint: -1.273, arm_right_3_joint: 0.738,
           arm_right_4_joint: -1.324, arm_right_5_joint: -0.193, arm_right_6_joint: 0.763,
           arm_right_7_joint: 0.262}
events:
  - {at: 1.0, contact: {effector: right_foot, enabled: false}}
  - {at: 10.0, move: {effector: right_foot, delta: [0.0, 0.0, 0.10], speed: 0.05}}
  - {at: 14.0, move: {effector: right_foot, delta: [0.0, 0.0, -0.10], speed: 0.05}}
  - {at: 18.0, contact: {effector: right_foot, enabled: true}}
