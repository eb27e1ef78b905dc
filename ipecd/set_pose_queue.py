"""set_pose requests handed from Zenoh's threads to the daemon's loop, each applied and answered once,
or refused once, never both.

Only the loop touches the estimator, so a request is queued in Zenoh's callback, in the order the
requests came, and its querier waits, in a thread of its own (zenoh_io), for the loop's answer.
SET_POSE_WAIT_S is half the querier's 2 s (zenoh_io.query): the daemon's own "not applied" reaches
the querier before it gives up, so that no request is applied after its querier was told it timed
out. Each request waits from when it arrived, however many arrive within one stall of the loop. A
lock per request, taken by the loop to apply it or by the waiting thread to give up, decides which.
"""

from __future__ import annotations

import functools
import queue
import threading
from collections import deque
from collections.abc import Callable

from ipecd.core.types import Pose2D
from ipecd.errors import IpecdError

SET_POSE_WAIT_S = 1.0

_Request = tuple[Pose2D, "queue.Queue[str | Exception]", threading.Lock]


class SetPoseQueue:
    """`submit` on Zenoh's threads, `serve` on the loop's."""

    def __init__(self) -> None:
        # deque.append and popleft are atomic, and an empty deque is one truth test for the loop (a
        # Queue takes a lock and raises Empty on every look)
        self._requests: deque[_Request] = deque()

    def __bool__(self) -> bool:
        """Requests wait for the loop."""
        return bool(self._requests)

    def submit(self, new_pose: Pose2D) -> Callable[[], str]:
        """Queue a request for the loop now; what is returned waits for the loop's answer."""
        reply: queue.Queue[str | Exception] = queue.Queue(maxsize=1)
        claim = threading.Lock()  # taken by the loop to apply it, or by the waiting thread to give up: never both
        self._requests.append((new_pose, reply, claim))
        return functools.partial(_await_answer, reply, claim)

    def serve(self, apply: Callable[[Pose2D], str]) -> None:
        """Apply every queued request whose querier still waits; `apply` returns the answer, or raises
        ValueError or IpecdError, which the querier is told."""
        while self._requests:  # only the loop takes from it: non-empty here means popleft succeeds
            new_pose, reply, claim = self._requests.popleft()
            if not claim.acquire(blocking=False):
                continue  # the querier was told it timed out: applying it now would contradict that
            try:
                reply.put(apply(new_pose))
            except (ValueError, IpecdError) as exc:
                reply.put(exc)


def _await_answer(reply: queue.Queue[str | Exception], claim: threading.Lock) -> str:
    """The loop's answer to one set_pose, or a ValueError after SET_POSE_WAIT_S: not applied, ever."""
    try:
        answer = reply.get(timeout=SET_POSE_WAIT_S)
    except queue.Empty:
        if claim.acquire(blocking=False):
            raise ValueError(f"the daemon did not apply set_pose within {SET_POSE_WAIT_S:g} s; "
                             "it will not be applied") from None
        try:  # the loop took it just now: its answer is coming, unless the loop failed in between
            answer = reply.get(timeout=SET_POSE_WAIT_S)
        except queue.Empty:
            raise ValueError("the daemon took set_pose but did not answer") from None
    if isinstance(answer, Exception):
        raise ValueError(f"set_pose failed: {answer}") from answer
    return answer
