# The paper's Fig. 6/7 "Rectangular Path Experiment", in simulation: a 7 x 4 m rectangle with smooth
# 90 deg turns (radius 0.5 m, no stop at the corners), 21.1 m per run (the caption of Fig. 7 says
# 21 m), slightly below 0.5 m/s on average. 10 runs cw and 10 ccw, each over 10 bumps of 10 mm (the
# paper's cable), under the right-side wheels of both vehicles in half of the runs and under the
# left-side ones in the other half. Every run starts and ends in the middle of a long side, on a
# straight. Bump positions are jittered by up to 0.2 m per run (seeded), so that runs differ.
description: "Paper Fig. 6/7: 7 x 4 m rectangle, 10 bumps per run, 10 runs cw + 10 ccw, bumps left/right"
seed: 7
path:
  - straight: 3.0
  - arc: {radius_m: 0.5, angle_deg: 90}
  - straight: 3.0
  - arc: {radius_m: 0.5, angle_deg: 90}
  - straight: 6.0
  - arc: {radius_m: 0.5, angle_deg: 90}
  - straight: 3.0
  - arc: {radius_m: 0.5, angle_deg: 90}
  - straight: 3.0
speed: {cruise_mps: 0.5, accel_mps2: 0.5, hold_start_s: 0.5, hold_end_s: 0.5}
bumps:
  robot_right:
    - {every_m: 2.0, start_m: 1.0, count: 10, height_m: 0.010, jitter_m: 0.2}
  trailer_right:
    - {every_m: 2.0, start_m: 1.0, count: 10, height_m: 0.010, jitter_m: 0.2}
runs:
  - {name: cw-right, mirror: true, bump_side: right, count: 5}
  - {name: cw-left, mirror: true, bump_side: left, count: 5}
  - {name: ccw-right, bump_side: right, count: 5}
  - {name: ccw-left, bump_side: left, count: 5}
report: return
