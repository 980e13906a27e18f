name: torso_pushes
description: >
  Paper Fig. 5 (whole-body damping). Double support; short forward pushes on the torso (60 N for
  0.15 s, every 4 s) with the SEIKO Controller running. The sagittal pelvis angular velocity (IMU
  gyro y) oscillates after each push; its logarithmic decrement grows with the measured-wrench-rate
  gain Kd (paper: ≈0.19 / 0.29 / 0.57 for Kd = 0 / 0.01 / 0.05). bench/bench_damping.py sweeps Kd.
robot: talos
duration: 14.0
controller: seiko
controller_gains: {gain_d: 0.02}
initial: {contacts: [left_foot, right_foot]}
events:
  - {at: 3.0, disturbance: {body: torso, force: [60, 0, 0], duration: 0.15}}
  - {at: 7.0, disturbance: {body: torso, force: [60, 0, 0], duration: 0.15}}
  - {at: 11.0, disturbance: {body: torso, force: [60, 0, 0], duration: 0.15}}
