"""The actor's outbox: flow control and resending of transition messages (no sockets).

An actor may have at most ``max_in_flight`` messages that replay has not acknowledged (an
``InsertAck`` says "everything of this incarnation up to seq was taken"). While the outbox is
full the actor waits, so a replay whose rate limiter holds batches back slows the actors
instead of dropping their data (Reverb's blocking insert with a bound on in-flight items).
Acknowledgements also arrive as heartbeats; when none released a message or vouched for the
waiting ones for ``resend_after_s`` (replay was down, or a message was sent before the route to
it existed and replay's acknowledgements stop short of the gap), every unacknowledged message
is due again and replay drops the ones it already has as duplicates.
"""

from __future__ import annotations

from collections import deque

__all__ = ["Outbox"]


class Outbox:
    """Messages sent and not yet acknowledged, oldest first.

    Args:
        incarnation: the actor incarnation whose acknowledgements count.
        max_in_flight: unacknowledged messages allowed before ``full``.
        resend_after_s: silence (no matching acknowledgement) before messages are resent.
    """

    def __init__(self, incarnation: str, max_in_flight: int, resend_after_s: float) -> None:
        if max_in_flight < 1:
            raise ValueError(f"max_in_flight must be >= 1, got {max_in_flight}")
        if not resend_after_s > 0:
            raise ValueError(f"resend_after_s must be > 0, got {resend_after_s}")
        self.incarnation = incarnation
        self.max_in_flight = max_in_flight
        self.resend_after_s = resend_after_s
        self._unacked: deque[tuple[int, bytes]] = deque()
        self._last_heard = 0.0
        self.acked_seq = -1
        self.resent = 0
        self.replay_pending = 0

    def __len__(self) -> int:
        return len(self._unacked)

    @property
    def full(self) -> bool:
        """Whether the actor must wait for an acknowledgement before sending more."""
        return len(self._unacked) >= self.max_in_flight

    def sent(self, seq: int, payload: bytes, now: float) -> None:
        """Record a message just put on the wire (sequence numbers increase)."""
        if self._unacked and seq <= self._unacked[-1][0]:
            raise ValueError(f"seq {seq} after {self._unacked[-1][0]}: must increase")
        if not self._unacked:
            self._last_heard = now
        self._unacked.append((seq, payload))

    def acknowledge(self, incarnation: str, seq: int, pending: int, now: float) -> int:
        """Apply an acknowledgement; returns how many messages left the outbox.

        It counts as hearing from replay (postponing a resend) when it releases a message or
        when replay holds back at least as many of this actor's messages as wait here; one
        that does neither means a waiting message did not arrive. An acknowledgement of
        another incarnation (a previous life of this actor) is ignored.
        """
        if incarnation != self.incarnation:
            return 0
        self.replay_pending = pending
        self.acked_seq = max(self.acked_seq, seq)
        released = 0
        while self._unacked and self._unacked[0][0] <= self.acked_seq:
            self._unacked.popleft()
            released += 1
        if released or pending >= len(self._unacked):
            self._last_heard = now
        return released

    def due_for_resend(self, now: float) -> list[bytes]:
        """The payloads to send again when replay has been silent too long (else [])."""
        if not self._unacked or now - self._last_heard < self.resend_after_s:
            return []
        self._last_heard = now
        self.resent += len(self._unacked)
        return [payload for _, payload in self._unacked]
