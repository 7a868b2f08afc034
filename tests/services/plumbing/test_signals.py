"""The stop flag a signal handler sets: a real signal delivered while the main thread holds
the flag's own lock (as when a second SIGHUP interrupts the first handler's `set`)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

SCENARIO = textwrap.dedent(
    """
    import os, signal, threading
    from services.plumbing.signals import StopEvent

    stop = {make}
    signal.signal(signal.SIGUSR1, lambda *_: stop.set())
    with stop._cond:  # the main thread inside the flag's lock, as inside Event.set
        os.kill(os.getpid(), signal.SIGUSR1)
        for _ in range(1000):  # bytecodes: CPython runs the handler between them
            pass
    assert stop.is_set() and stop.wait(0.0)
    print("stopped")
    """
)


def _run(make: str, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", SCENARIO.format(make=make)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_a_signal_inside_the_flags_own_lock_still_stops():
    done = _run("StopEvent()", timeout=60)
    assert done.returncode == 0 and done.stdout.strip() == "stopped", done.stderr


def test_a_plain_threading_event_deadlocks_there():
    """Why the services do not use `threading.Event`: the same scenario never returns."""
    with pytest.raises(subprocess.TimeoutExpired):
        _run("threading.Event()", timeout=5)


def test_wait_times_out_and_returns_once_set_from_another_thread():
    import threading

    from services.plumbing.signals import StopEvent

    stop = StopEvent()
    assert not stop.wait(0.05) and not stop.is_set()
    threading.Timer(0.05, stop.set).start()
    assert stop.wait(10.0) and stop.is_set()
