# The paper's Table I: a 10 mm bump under a 75 mm wheel of a robot with a 340 mm wheelbase.
# `ipecd simulate` prints the model's figures (bumps.table1) beside the paper's 2.63 mm, 0.44 deg and
# 77 mm, and drives this short check: one bump under the robot's left wheel, cleared 0.4 m after the
# start (the wheel climbs at 0.3252 m over a horizontal span of 2c = 74.8 mm), then exactly 10 m more
# straight ahead, so that dead reckoning's lateral error at the end is e_lat(10 m).
description: "Paper Table I: one 10 mm bump under a 75 mm wheel, b = 340 mm, then 10 m straight"
seed: 1
robot: {wheelbase_m: 0.340, wheel_radius_m: 0.075}
path:
  - straight: 10.4
speed: {cruise_mps: 0.5, accel_mps2: 0.5, hold_start_s: 0.5, hold_end_s: 0.5}
bumps:
  robot_left:
    - {every_m: 1.0, start_m: 0.3251669, count: 1, height_m: 0.010}
report: table1
