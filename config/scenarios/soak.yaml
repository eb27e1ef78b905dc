# The soak (bench/soak.py, tests/test_soak_short.py): a closed 5 x 2 m loop with 0.5 m corners,
# about 13.1 m and 28 s per lap at 0.5 m/s, driven again and again with `ipecd emulate --loop`, over
# random bumps, with every fault a bad bus shows. The probabilistic faults (drops, duplicates,
# reordering, jitter, garbage, error frames) go on for as long as the emulator runs. The timed ones
# (restarts, silences, encoder and sensor faults, implausible jumps) are in world time and are not
# repeated by --loop: one of each kind falls in the first 2 minutes (the CI soak), the rest were drawn
# once at random (seed 2026, one every 40-100 s) over 30 minutes. Silences are longer than the
# daemon's sync.stale_after_s (0.5 s) so that the status goes `stale` and back.
description: "Soak: a 5 x 2 m loop for --loop, random bumps, every bus fault, timed faults over 30 min"
seed: 9
path:  # starts with a turn and ends on the long straight, so that the trailer is aligned again (phi
       # within 0.05 deg of 0) when --loop starts the next lap with the trailer straight behind
  - arc: {radius_m: 0.5, angle_deg: 90}
  - straight: 1.0
  - arc: {radius_m: 0.5, angle_deg: 90}
  - straight: 4.0
  - arc: {radius_m: 0.5, angle_deg: 90}
  - straight: 1.0
  - arc: {radius_m: 0.5, angle_deg: 90}
  - straight: 4.0
speed: {cruise_mps: 0.5, accel_mps2: 0.5, hold_start_s: 0.2, hold_end_s: 0.2}
systematic:
  robot: {E_d: 1.005, E_b: 1.01}
bumps:
  robot_left: [{per_m: 0.5, height_range_m: [0.002, 0.010]}]
  robot_right: [{per_m: 0.5, height_range_m: [0.002, 0.010]}]
  trailer_left: [{per_m: 0.2, height_range_m: [0.002, 0.005]}]
  trailer_right: [{per_m: 0.2, height_range_m: [0.002, 0.005]}]
faults:
  drop: {robot: 0.01, trailer: 0.01, joint: 0.01, sync: 0.005}
  duplicate: 0.01
  reorder: true
  jitter_s: 0.004
  garbage_hz: 5.0
  error_frames_hz: 1.0
  restarts:
    - {node: robot, at_s: 20.0}
    - {node: trailer, at_s: 50.0}
    - {node: joint, at_s: 80.0}
    - {node: robot, at_s: 246.0}
    - {node: joint, at_s: 894.2}
    - {node: robot, at_s: 1180.2}
    - {node: joint, at_s: 1245.8}
    - {node: joint, at_s: 1797.1}
  silent:
    - {node: joint, from_s: 30.0, to_s: 31.0}
    - {node: robot, from_s: 65.0, to_s: 65.8}
    - {node: trailer, from_s: 100.0, to_s: 101.2}
    - {node: robot, from_s: 558.1, to_s: 559.2}
    - {node: trailer, from_s: 710.8, to_s: 712.5}
    - {node: trailer, from_s: 966.5, to_s: 967.0}
    - {node: robot, from_s: 1478.8, to_s: 1480.5}
    - {node: robot, from_s: 1671.2, to_s: 1672.6}
  encoder_faults:
    - {node: robot, wheel: right, from_s: 40.0, to_s: 40.5}
    - {node: trailer, wheel: left, from_s: 513.3, to_s: 513.5}
    - {node: robot, wheel: right, from_s: 1107.0, to_s: 1107.9}
    - {node: trailer, wheel: right, from_s: 1338.3, to_s: 1339.0}
    - {node: trailer, wheel: right, from_s: 1738.6, to_s: 1739.3}
  joint_faults:
    - {from_s: 70.0, to_s: 70.3}
    - {from_s: 167.1, to_s: 167.6}
    - {from_s: 339.7, to_s: 340.0}
    - {from_s: 426.7, to_s: 427.1}
    - {from_s: 810.8, to_s: 811.2}
    - {from_s: 1437.2, to_s: 1437.5}
    - {from_s: 1576.5, to_s: 1577.0}
    - {from_s: 1622.7, to_s: 1623.0}
  implausible:
    - {node: trailer, at_s: 90.0, ticks: 180000}
    - {node: trailer, at_s: 647.0, ticks: 210218}
    - {node: trailer, at_s: 1045.2, ticks: -293380}
