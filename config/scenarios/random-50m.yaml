# The general target: about 50 m of mixed straights and arcs both ways, one stretch in reverse, random
# bumps under all four wheels (about one per metre per wheel, 2 to 15 mm high), and systematic errors
# on both vehicles (the robot at the limits the estimator is specified for: E_d 1.01, E_b 1.03; the
# trailer, built as a precision instrument, smaller ones).
description: "54 m mixed path with one reverse, random bumps on all four wheels, E_d 1.01, E_b 1.03"
seed: 50
systematic:
  robot: {E_d: 1.01, E_b: 1.03}
  trailer: {E_d: 1.005, E_b: 1.01}
joint: {noise_rad: 0.0}
path:
  - straight: 5.0
  - arc: {radius_m: 2.0, angle_deg: 90}
  - straight: 4.0
  - arc: {radius_m: 3.0, angle_deg: -120}
  - straight: 6.0
  - arc: {radius_m: 1.5, angle_deg: 180}
  - straight: 4.0
  - straight: -1.5
  - arc: {radius_m: 2.5, angle_deg: -90}
  - straight: 5.0
  - arc: {radius_m: 4.0, angle_deg: 60}
  - straight: 3.0
  - arc: {radius_m: 1.0, angle_deg: -90}
  - straight: 2.0
speed: {cruise_mps: 0.5, accel_mps2: 0.5, hold_start_s: 0.5, hold_end_s: 0.5}
bumps:
  robot_left: [{per_m: 1.0, height_range_m: [0.002, 0.015]}]
  robot_right: [{per_m: 1.0, height_range_m: [0.002, 0.015]}]
  trailer_left: [{per_m: 1.0, height_range_m: [0.002, 0.015]}]
  trailer_right: [{per_m: 1.0, height_range_m: [0.002, 0.015]}]
report: final
