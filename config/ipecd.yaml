# ipecd configuration (a contract: the keys and their meaning do not change).
# Every key is optional; a missing key takes the default shown here. `ipecd check-config FILE --keys`
# prints the effective configuration and every key's unit and meaning. Command-line flags override.
# A key given twice in one mapping is refused (YAML would keep the last one silently).
# Numbers: YAML reads 5e-2 as text (an exponent needs a '.' and a sign): write 5.0e-2 or 0.05.

name: robot1                      # Zenoh key prefix is ipecd/<name>/   [A-Za-z0-9_-]+

can:
  interface: socketcan            # any python-can interface name (socketcan, virtual, udp_multicast, pcan, ...)
  channel: vcan0                  # --iface overrides; socketcan: an interface name, udp_multicast: a multicast group
  ids: {sync: 0x080, robot: 0x181, trailer: 0x182, joint: 0x183}   # 11-bit identifiers, distinct
  reopen_max_s: 5.0               # s, [0.1, 300]: longest back-off between attempts to reopen a lost bus (from 0.1 s, doubling)

sync:
  produce: true                   # the daemon sends SYNC; false: follow another master's SYNC
  rate_hz: 100                    # Hz, (0, 5000]: SYNC (sampling) rate
  timer: daemon                   # daemon | kernel: who keeps the SYNC schedule; kernel (socketcan only) misses
                                  # no slot when the daemon is late: docs/sync-timer.md; refused with produce: false
  stale_after_s: 0.5              # s, (0, 60]: a node none of whose answers is used this long makes the status `stale`
                                  # at least 2 SYNC periods plus the answer window in periods (0.07 s here, 5 s at 1 Hz)
  answer_window_s: 0.05           # s, (0, 2]: how long a sample waits for late answers before it is used incomplete (3..100 SYNC periods)

# Differential drives. wheelbase_m: m, (0, 10]; wheel_radius_m: m, (0, 2]; ticks_per_rev: counts, >0
robot:   {wheelbase_m: 0.340, wheel_radius_m: 0.075, ticks_per_rev: 8000}
trailer: {wheelbase_m: 0.340, wheel_radius_m: 0.075, ticks_per_rev: 8000}

# offset_m: m, [0, 10]: hitch behind the robot centre, on its axis
# link_length_m: m, (0, 10]: hitch to trailer axle centre (the link is rigid with the trailer)
hitch:   {offset_m: 0.300, link_length_m: 0.500}

# bits: [1, 16], significant low bits of angle_raw; zero: counts, [0, 2^bits): reading when aligned;
# direction: 1 or -1, so that phi = theta_robot - theta_trailer is counter-clockwise positive
joint:   {bits: 14, zero: 0, direction: 1}

estimator:
  method: ipec                    # ipec | ipec-1994 | dead-reckoning   (--estimator overrides)
  max_speed_mps: 3.0              # m/s, (0, 100]: a wheel delta above this speed times dt is rejected

zenoh:
  mode: peer                      # peer | client | router
  connect: []                     # endpoints, e.g. [tcp/192.0.2.1:7447]
  listen: []                      # endpoints, e.g. [tcp/0.0.0.0:7447]
  multicast_scouting: true        # discover peers by UDP multicast
  config_file: null               # a full Zenoh JSON5 config; keys above that differ from their defaults win;
                                  # a relative path is relative to this file's directory; no ~ or $VARIABLE

publish:
  rate_hz: null                   # Hz, (0, 5000]: decimate poses; null: one pose per sample
                                  # one sample in round(sync.rate_hz / rate_hz): 60 at 100 Hz publishes 50

state_file: null                  # last pose, saved atomically; null: $STATE_DIRECTORY/pose.json under systemd;
                                  # a relative path is relative to this file's directory; no ~ or $VARIABLE
resume: false                     # start from the pose in state_file instead of the origin
state_save_interval_s: 5.0        # s, (0, 3600]
