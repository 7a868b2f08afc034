"""The actor's outbox: the window, acknowledgements per incarnation, resending after silence."""

from __future__ import annotations

import pytest

from services.actor.outbox import Outbox


def test_window_fills_and_an_ack_releases_everything_up_to_its_seq():
    box = Outbox("7", max_in_flight=2, resend_after_s=1.0)
    box.sent(0, b"a", now=0.0)
    assert not box.full
    box.sent(1, b"b", now=0.1)
    assert box.full and len(box) == 2
    assert box.acknowledge("7", 0, pending=1, now=0.2) == 1
    assert not box.full and box.acked_seq == 0 and box.replay_pending == 1
    box.sent(2, b"c", now=0.3)
    assert box.acknowledge("7", 2, pending=0, now=0.4) == 2
    assert len(box) == 0 and box.acked_seq == 2


def test_acks_of_another_incarnation_are_ignored():
    box = Outbox("new", max_in_flight=1, resend_after_s=1.0)
    box.sent(0, b"a", now=0.0)
    assert box.acknowledge("old", 50, pending=0, now=0.5) == 0
    assert box.full
    # Not hearing from replay for this incarnation makes the message due again.
    assert box.due_for_resend(now=1.01) == [b"a"]


def test_resend_only_after_silence_and_heartbeats_postpone_it():
    box = Outbox("1", max_in_flight=4, resend_after_s=2.0)
    box.sent(0, b"a", now=0.0)
    box.sent(1, b"b", now=0.5)
    assert box.due_for_resend(now=1.9) == []
    box.acknowledge("1", -1, pending=2, now=1.9)  # heartbeat: replay holds them
    assert box.due_for_resend(now=3.0) == []
    assert box.due_for_resend(now=3.95) == [b"a", b"b"]
    assert box.resent == 2
    assert box.due_for_resend(now=4.0) == []  # the timer restarts at a resend


def test_sequence_numbers_must_increase_and_bounds_are_checked():
    box = Outbox("1", max_in_flight=2, resend_after_s=1.0)
    box.sent(3, b"a", now=0.0)
    with pytest.raises(ValueError, match="must increase"):
        box.sent(3, b"b", now=0.1)
    with pytest.raises(ValueError, match="max_in_flight"):
        Outbox("1", max_in_flight=0, resend_after_s=1.0)


def test_an_ack_that_stops_short_of_a_lost_message_does_not_postpone_its_resend():
    """Message 0 never reached replay: its acks stay at -1 with nothing held, which is not
    hearing that the waiting messages are safe, so both are resent after the silence."""
    box = Outbox("1", max_in_flight=2, resend_after_s=2.0)
    box.sent(0, b"a", now=0.0)
    box.sent(1, b"b", now=0.1)
    for t in (0.5, 1.0, 1.5, 1.9):
        assert box.acknowledge("1", -1, pending=0, now=t) == 0
    assert box.due_for_resend(now=2.05) == [b"a", b"b"]
    assert box.acknowledge("1", 1, pending=0, now=2.2) == 2 and len(box) == 0
