# A short fault scenario (about 15 s: 3 m straight, a 1 m radius left quarter turn, 2 m straight,
# 10 mm bumps every metre under the robot left wheel). The `faults:` section is what the emulator
# (ipecd emulate) injects on the bus; `ipecd simulate` ignores it. Times are scenario time, s.
# Bus noise: frames that are not protocol v1 (wrong DLC, unknown IDs, RTR, extended IDs) at 50 Hz
# and CAN error frames at 5 Hz where the interface can carry them.
description: "Fault: 50 Hz of garbage frames and 5 Hz of error frames"
seed: 104
speed: {cruise_mps: 0.5, accel_mps2: 0.5, hold_start_s: 0.5, hold_end_s: 0.5}
path:
  - straight: 3.0
  - arc: {radius_m: 1.0, angle_deg: 90}
  - straight: 2.0
bumps:
  robot_left: [{every_m: 1.0, start_m: 0.5, height_m: 0.010}]
faults:
  garbage_hz: 50.0
  error_frames_hz: 5.0
