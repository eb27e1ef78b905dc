"""Cost of protocol v1 per frame: the Codec's precompiled fast path against cantools, in µs per frame.

    python bench/bench_protocol.py [--frames N]

Each figure is the best of 5 runs of N calls (the least disturbed by the other processes on the
machine). The receive loop's budget at 100 Hz is 4 frames per 10 ms; the target is decode < 2 µs.
The last rows are the other end of a sample, its pose JSON line: ipecd's `pose.dumps` (orjson)
against `json.dumps` of the same message (README's dependency table cites them).
"""

from __future__ import annotations

import argparse
import json
import platform
import timeit


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000, help="calls per run (default: 100000)")
    args = parser.parse_args(argv)

    import can
    import cantools

    from ipecd import pose, resources
    from ipecd.core.types import Estimate, JointReading, Pose2D, WheelReading
    from ipecd.errors import ProtocolError
    from ipecd.protocol import Codec

    codec = Codec()
    db = cantools.database.load_file(str(resources.dbc_path()))
    wheels = codec.encode_wheels("robot", WheelReading(0x123456, 0x0ABCDE, 0x80), 42)
    joint = codec.encode_joint(JointReading(8192, 0), 42)
    sync = codec.encode_sync(42)
    short = can.Message(arbitration_id=0x181, data=bytes(6), is_extended_id=False)
    robot_db = db.get_message_by_name("ROBOT_WHEELS")
    wheel_signals = robot_db.decode(bytes(wheels.data), decode_choices=False)
    message = pose.estimate_message(Estimate(123456, 1765650000.123456, Pose2D(12.345678901, -4.567890123, 1.2345678),
                                             Pose2D(11.90123456, -4.9012345, 1.10234567), 0.2154321, 1.234e-4,
                                             -3.456e-5, "ipec"))

    def rejected() -> None:
        try:
            codec.decode(short)
        except ProtocolError:
            pass

    cases = [
        ("decode ROBOT_WHEELS", "Codec.decode", lambda: codec.decode(wheels)),
        ("decode ROBOT_WHEELS", "cantools db.decode_message",
         lambda: db.decode_message(wheels.arbitration_id, wheels.data, decode_choices=False)),
        ("decode JOINT_ANGLE", "Codec.decode", lambda: codec.decode(joint)),
        ("decode JOINT_ANGLE", "cantools db.decode_message",
         lambda: db.decode_message(joint.arbitration_id, joint.data, decode_choices=False)),
        ("decode SYNC", "Codec.decode", lambda: codec.decode(sync)),
        ("reject wrong DLC", "Codec.decode + except", rejected),
        ("encode ROBOT_WHEELS", "Codec.encode_wheels (-> can.Message)",
         lambda: codec.encode_wheels("robot", WheelReading(0x123456, 0x0ABCDE, 0x80), 42)),
        ("encode ROBOT_WHEELS", "cantools Message.encode (bytes only)", lambda: robot_db.encode(wheel_signals)),
        ("build can.Message", "can.Message(...) alone, for scale",
         lambda: can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False)),
        ("pose JSON line", "ipecd pose.dumps (orjson)", lambda: pose.dumps(message)),
        ("pose JSON line", "json.dumps, the same separators", lambda: json.dumps(message, separators=(",", ":"))),
    ]
    print(f"protocol v1 cost per frame, CPython {platform.python_version()}, best of 5 x {args.frames} calls")
    print(f"{'operation':<22} {'implementation':<40} {'µs/call':>9}")
    for what, how, fn in cases:
        best = min(timeit.repeat(fn, number=args.frames, repeat=5)) / args.frames
        print(f"{what:<22} {how:<40} {best * 1e6:9.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
