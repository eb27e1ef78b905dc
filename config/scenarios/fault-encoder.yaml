# A short fault scenario (about 15 s: 3 m straight, a 1 m radius left quarter turn, 2 m straight,
# 10 mm bumps every metre under the robot left wheel). The `faults:` section is what the emulator
# (ipecd emulate) injects on the bus; `ipecd simulate` ignores it. Times are scenario time, s.
# A wheel encoder fails for a second (fault bit set, count frozen) and a counter jumps by 200000
# counts for one sample (an implausible delta the plausibility gate must reject).
description: "Fault: the robot left encoder fails 3-4 s; a one-sample jump of 200000 counts at 6 s"
seed: 106
speed: {cruise_mps: 0.5, accel_mps2: 0.5, hold_start_s: 0.5, hold_end_s: 0.5}
path:
  - straight: 3.0
  - arc: {radius_m: 1.0, angle_deg: 90}
  - straight: 2.0
bumps:
  robot_left: [{every_m: 1.0, start_m: 0.5, height_m: 0.010}]
faults:
  encoder_faults: [{node: robot, wheel: left, from_s: 3.0, to_s: 4.0}]
  implausible: [{node: trailer, at_s: 6.0, ticks: 200000}]
