# Counter wrap: every counter starts a few hundred counts from the 2^24 boundary. The robot first
# backs up 0.3 m (the trailer's right counter, starting at 300, wraps downwards through 0), then
# drives forwards (the others, starting just below 2^24 = 16777216, wrap upwards through 0).
# No bus faults: the wrap must be invisible to the estimator.
description: "Counter wrap: counters start near 2^24 and near 0, wrap both ways"
seed: 108
initial_counts: {robot_left: 16777000, robot_right: 16776900, trailer_left: 16777100, trailer_right: 300}
speed: {cruise_mps: 0.5, accel_mps2: 0.5, hold_start_s: 0.5, hold_end_s: 0.5}
path:
  - straight: -0.3
  - straight: 3.0
  - arc: {radius_m: 1.0, angle_deg: 90}
  - straight: 2.0
bumps:
  robot_left: [{every_m: 1.0, start_m: 0.5, height_m: 0.010}]
report: final
