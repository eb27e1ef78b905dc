# A short fault scenario (about 15 s: 3 m straight, a 1 m radius left quarter turn, 2 m straight,
# 10 mm bumps every metre under the robot left wheel). The `faults:` section is what the emulator
# (ipecd emulate) injects on the bus; `ipecd simulate` ignores it. Times are scenario time, s.
# The hitch encoder falls silent from 4 to 5 s, then reports a sensor fault from 6 to 6.5 s.
description: "Fault: the joint node is silent for 1 s, then flags a sensor fault for 0.5 s"
seed: 103
speed: {cruise_mps: 0.5, accel_mps2: 0.5, hold_start_s: 0.5, hold_end_s: 0.5}
path:
  - straight: 3.0
  - arc: {radius_m: 1.0, angle_deg: 90}
  - straight: 2.0
bumps:
  robot_left: [{every_m: 1.0, start_m: 0.5, height_m: 0.010}]
faults:
  silent: [{node: joint, from_s: 4.0, to_s: 5.0}]
  joint_faults: [{from_s: 6.0, to_s: 6.5}]
