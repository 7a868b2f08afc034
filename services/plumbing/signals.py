"""A stop flag that signal handlers may set (services, the launcher, the router)."""

from __future__ import annotations

import threading

__all__ = ["StopEvent"]


class StopEvent:
    """``threading.Event``'s set / is_set / wait on a re-entrant lock, so a signal handler may
    set it whatever the main thread was doing. CPython runs handlers in the main thread between
    bytecodes; a second SIGHUP that arrives while the first handler is inside
    ``threading.Event.set`` (its lock held, and not re-entrant) deadlocks the service. A CI run
    of the dashboard test left a learner that way."""

    def __init__(self) -> None:
        self._cond = threading.Condition(threading.RLock())
        self._flag = False

    def is_set(self) -> bool:
        return self._flag

    def set(self) -> None:
        with self._cond:
            self._flag = True
            self._cond.notify_all()

    def wait(self, timeout: float | None = None) -> bool:
        """True once set; False when ``timeout`` seconds passed first."""
        with self._cond:
            return self._flag or self._cond.wait_for(lambda: self._flag, timeout)
