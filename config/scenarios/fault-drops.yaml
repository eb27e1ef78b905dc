# A short fault scenario (about 15 s: 3 m straight, a 1 m radius left quarter turn, 2 m straight,
# 10 mm bumps every metre under the robot left wheel). The `faults:` section is what the emulator
# (ipecd emulate) injects on the bus; `ipecd simulate` ignores it. Times are scenario time, s.
# Lost and repeated frames: every node loses some answers, some SYNCs are lost, a few duplicated.
description: "Fault: random frame drops per node and lost SYNCs, some duplicates"
seed: 101
speed: {cruise_mps: 0.5, accel_mps2: 0.5, hold_start_s: 0.5, hold_end_s: 0.5}
path:
  - straight: 3.0
  - arc: {radius_m: 1.0, angle_deg: 90}
  - straight: 2.0
bumps:
  robot_left: [{every_m: 1.0, start_m: 0.5, height_m: 0.010}]
faults:
  drop: {robot: 0.05, trailer: 0.05, joint: 0.05, sync: 0.02}
  duplicate: 0.02
