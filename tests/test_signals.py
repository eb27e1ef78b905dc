"""ipecd.signals: a signal that arrives while the main thread holds the stop event's lock still stops it.

The race it closes is a few microseconds wide (`ipecd emulate --sync` hit it once in CI, at 1 kHz),
so the test makes it certain instead: it holds the event's lock, which `Event.wait` holds for a few
bytecodes, while the signal is handled. That lock is private to `threading`; nothing else puts the
main thread exactly there. Each case runs in its own process, so that a deadlock is a timeout.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

HELD_LOCK = textwrap.dedent("""
    import signal, threading, time
    from ipecd import signals
    stop = threading.Event()
    {install}
    with stop._cond:  # where Event.wait is between two of its bytecodes
        signal.raise_signal(signal.SIGTERM)
        time.sleep(0.01)  # a call: the pending signal's handler runs here, the lock still held
    print("stopped" if stop.wait(10) else "not stopped", flush=True)
""")
ANSWERED = "signals.handle({signal.SIGTERM: stop.set})"
IN_HANDLER = "signal.signal(signal.SIGTERM, lambda *_: stop.set())"  # what ipecd did before


def run(install: str, timeout_s: float) -> subprocess.CompletedProcess[str] | None:
    try:
        return subprocess.run([sys.executable, "-c", HELD_LOCK.format(install=install)], capture_output=True,
                              text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return None


def test_the_signal_is_answered_after_the_lock_is_released() -> None:
    done = run(ANSWERED, timeout_s=20)
    assert done is not None, "deadlocked: the handler waited for the lock its own thread holds"
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "stopped"


def test_event_set_inside_the_handler_deadlocks_there() -> None:
    """The fault itself, so that the first test's setup is known to reach it."""
    if run(IN_HANDLER, timeout_s=5) is not None:  # it would say "stopped" within 0.1 s
        pytest.fail("Event.set in the handler did not deadlock: the held-lock setup no longer reaches the race")


def test_later_calls_replace_the_action_and_each_signal_is_answered() -> None:
    script = textwrap.dedent("""
        import os, signal, threading
        from ipecd import signals
        first, second, hup = threading.Event(), threading.Event(), threading.Event()
        signals.handle({signal.SIGTERM: first.set, signal.SIGHUP: hup.set})
        signals.handle({signal.SIGTERM: second.set})
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGHUP)
        print(second.wait(10), hup.wait(10), first.is_set(), threading.active_count())
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=20)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["True", "True", "False", "2"]  # one dispatch thread for both calls
