# A short fault scenario (about 15 s: 3 m straight, a 1 m radius left quarter turn, 2 m straight,
# 10 mm bumps every metre under the robot left wheel). The `faults:` section is what the emulator
# (ipecd emulate) injects on the bus; `ipecd simulate` ignores it. Times are scenario time, s.
# Every order of arrival: the three answers of a sample are shuffled, delayed by up to 3 ms each,
# and sometimes sent twice.
description: "Fault: answers reordered within a sample, 3 ms jitter, 5 % duplicates"
seed: 105
speed: {cruise_mps: 0.5, accel_mps2: 0.5, hold_start_s: 0.5, hold_end_s: 0.5}
path:
  - straight: 3.0
  - arc: {radius_m: 1.0, angle_deg: 90}
  - straight: 2.0
bumps:
  robot_left: [{every_m: 1.0, start_m: 0.5, height_m: 0.010}]
faults:
  reorder: true
  jitter_s: 0.003
  duplicate: 0.05
