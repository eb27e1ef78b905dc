# UMBmark (Borenstein & Feng 1996): a 4 x 4 m square driven n = 5 times clockwise and 5 times
# counter-clockwise, stopping and turning in place at every corner, on a robot with the benchmark's
# typical systematic errors: unequal wheel diameters E_d = D_R/D_L = 1.01 and a wheelbase 2 % longer
# than its nominal value (E_b = 1.02). No bumps. `ipecd simulate` prints E_max,syst per method: the
# larger distance of the centres of gravity of the cw and of the ccw return errors from the origin.
description: "UMBmark: 4 x 4 m square, 5 cw + 5 ccw, robot E_d = 1.01, E_b = 1.02, no bumps"
seed: 11
systematic:
  robot: {E_d: 1.01, E_b: 1.02}
path:
  - straight: 4.0
  - arc: {radius_m: 0, angle_deg: 90}
  - straight: 4.0
  - arc: {radius_m: 0, angle_deg: 90}
  - straight: 4.0
  - arc: {radius_m: 0, angle_deg: 90}
  - straight: 4.0
  - arc: {radius_m: 0, angle_deg: 90}
speed: {cruise_mps: 0.4, accel_mps2: 0.5, stop_between: true, hold_start_s: 0.5, hold_end_s: 0.5}
runs:
  - {name: cw, mirror: true, count: 5}
  - {name: ccw, count: 5}
report: umbmark
