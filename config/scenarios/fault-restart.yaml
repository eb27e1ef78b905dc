# A short fault scenario (about 15 s: 3 m straight, a 1 m radius left quarter turn, 2 m straight,
# 10 mm bumps every metre under the robot left wheel). The `faults:` section is what the emulator
# (ipecd emulate) injects on the bus; `ipecd simulate` ignores it. Times are scenario time, s.
# Node restarts: the trailer node restarts at 5 s and the robot node at 8 s (restart bit set,
# counters back to 0); the estimator must re-baseline without losing distance.
description: "Fault: the trailer node restarts at 5 s, the robot node at 8 s"
seed: 102
speed: {cruise_mps: 0.5, accel_mps2: 0.5, hold_start_s: 0.5, hold_end_s: 0.5}
path:
  - straight: 3.0
  - arc: {radius_m: 1.0, angle_deg: 90}
  - straight: 2.0
bumps:
  robot_left: [{every_m: 1.0, start_m: 0.5, height_m: 0.010}]
faults:
  restarts: [{node: trailer, at_s: 5.0}, {node: robot, at_s: 8.0}]
