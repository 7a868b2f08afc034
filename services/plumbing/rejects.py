"""Counting the messages a service drops: every reject counted, the first of each kind logged.

A service decodes with `services.plumbing.wire.decode` and hands every `WireError` here, so bad
input is
dropped with one log line per kind of problem and a count in the service's stats, and the service
keeps running. `services.plumbing.wire.RejectCounter` is this class.
"""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from services.plumbing.wire import WireError


class RejectCounter:
    """Counts rejected messages per `Problem` and logs the first of each kind once.

    Thread-safe: a service's receive threads may share one counter.

    Args:
        logger: where the first reject of each kind is logged (warning level);
            default the `services.plumbing.wire` logger.
        what: what the counter guards, used in the log line (e.g. "transitions").
    """

    def __init__(self, logger: logging.Logger | None = None, what: str = "message") -> None:
        self._logger = logger if logger is not None else logging.getLogger("adfq.wire")
        self._what = what
        self._counts: dict[str, int] = {}
        self._lock = threading.Lock()

    def reject(self, err: WireError, source: str | None = None) -> None:
        """Count `err`; log it if it is the first reject of its kind.

        Args:
            err: the error `decode` raised.
            source: where the message came from (e.g. the key expression), for the log.
        """
        with self._lock:
            count = self._counts.get(err.kind.value, 0) + 1
            self._counts[err.kind.value] = count
        if count == 1:
            origin = f" from {source}" if source else ""
            self._logger.warning(
                "dropped a %s%s (%s): %s; further %r rejects are only counted",
                self._what,
                origin,
                err.kind.value,
                err.detail,
                err.kind.value,
            )

    @property
    def counts(self) -> dict[str, int]:
        """Rejects so far per problem kind (`Problem` value -> count); a copy."""
        with self._lock:
            return dict(self._counts)

    @property
    def total(self) -> int:
        """All rejects so far."""
        with self._lock:
            return sum(self._counts.values())
