# A short fault scenario (about 15 s: 3 m straight, a 1 m radius left quarter turn, 2 m straight,
# 10 mm bumps every metre under the robot left wheel). The `faults:` section is what the emulator
# (ipecd emulate) injects on the bus; `ipecd simulate` ignores it. Times are scenario time, s.
# Every fault at once, at rates a bad bus might show.
description: "Fault: drops, duplicates, reordering, jitter, a restart, an encoder fault, silence, garbage"
seed: 107
speed: {cruise_mps: 0.5, accel_mps2: 0.5, hold_start_s: 0.5, hold_end_s: 0.5}
path:
  - straight: 3.0
  - arc: {radius_m: 1.0, angle_deg: 90}
  - straight: 2.0
bumps:
  robot_left: [{every_m: 1.0, start_m: 0.5, height_m: 0.010}]
faults:
  drop: {robot: 0.02, trailer: 0.02, joint: 0.02, sync: 0.01}
  duplicate: 0.02
  reorder: true
  jitter_s: 0.002
  restarts: [{node: trailer, at_s: 5.0}]
  encoder_faults: [{node: robot, wheel: right, from_s: 7.0, to_s: 7.5}]
  joint_faults: [{from_s: 9.0, to_s: 9.2}]
  silent: [{node: joint, from_s: 2.0, to_s: 2.5}]
  garbage_hz: 20.0
  error_frames_hz: 2.0
  implausible: [{node: robot, at_s: 11.0, ticks: -150000}]
