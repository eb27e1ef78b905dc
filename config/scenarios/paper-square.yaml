# The paper's Fig. 5 simulation (Borenstein, IROS '94, section 4): an approximately square path of
# about 18 m, 10 mm bumps every 0.5 m, always under the robot's LEFT wheel (so that successive errors
# do not cancel), the trailer joined 300 mm behind the robot centre with a 500 mm link.
# A square of 4.77 m sides (between the lines of its straights: 3.5 m + 2 x 2/pi m), counter-clockwise,
# with smooth corners: each corner is a 90 deg arc 1.0 m long (radius 2/pi m) between 3.5 m straights.
# The run starts and ends on the first side, 1.5 m after the last corner, so the trailer has nearly
# swung back behind the robot at the end (hitch angle 3.3 deg): 2 + 3 x 3.5 + 1.5 + 4 x 1 = 18 m.
description: "Paper Fig. 5: 18 m round a 4.77 m square, 10 mm bumps every 0.5 m under the robot's left wheel"
seed: 5
hitch: {offset_m: 0.300, link_length_m: 0.500}
path:
  - straight: 2.0
  - arc: {radius_m: 0.63661977, angle_deg: 90}
  - straight: 3.5
  - arc: {radius_m: 0.63661977, angle_deg: 90}
  - straight: 3.5
  - arc: {radius_m: 0.63661977, angle_deg: 90}
  - straight: 3.5
  - arc: {radius_m: 0.63661977, angle_deg: 90}
  - straight: 1.5
speed: {cruise_mps: 0.5, accel_mps2: 0.5, hold_start_s: 0.5, hold_end_s: 0.5}
bumps:
  robot_left:
    - {every_m: 0.5, start_m: 0.5, height_m: 0.010}
report: final
