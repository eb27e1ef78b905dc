"""docs/subscribe.md: the snippet a user copies really receives the daemon's poses."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from zenoh_helpers import LineReader, free_endpoint, pose_payload, zcfg

from ipecd import zenoh_io

DOC = Path(__file__).resolve().parent.parent / "docs" / "subscribe.md"
DOC_ENDPOINT = "tcp/127.0.0.1:7447"


def test_the_documented_snippet_prints_poses():
    (snippet,) = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)
    assert DOC_ENDPOINT in snippet and "ipecd/robot1/pose" in snippet
    endpoint = free_endpoint()
    # the snippet exactly as documented, but for the port: tests use a free port, never 7447
    code = snippet.replace(DOC_ENDPOINT, endpoint)
    with zenoh_io.open_session(zcfg(listen=(endpoint,))) as session:
        link = zenoh_io.DaemonLink(session, "ipecd/robot1")
        user = subprocess.Popen([sys.executable, "-u", "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        try:
            out = LineReader(user.stdout)
            seq = 0
            deadline = time.monotonic() + 30
            while len(out.lines) < 5 and time.monotonic() < deadline:
                link.put_pose(pose_payload(seq))
                seq += 1
                time.sleep(0.02)
            user.send_signal(signal.SIGINT)  # "Ctrl-C stops the loop"
            user.wait(10)
        finally:
            user.kill()
            link.close()
    assert len(out.lines) >= 5, user.stderr.read()
    first = int(out.lines[0].split()[0])
    for i, line in enumerate(out.lines[:5]):
        s = first + i
        assert line == f"{s} {0.001 * s} -0.5 0.25"  # seq, robot x, y, theta of pose_payload(s)
