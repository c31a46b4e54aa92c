"""The actor's side of acknowledged inserts (fusionrl/replay/ack_window.py), alone: no zenoh, no
threads, the test passes the times. A full window has no room until an ack frees one; a message
skipped by a later message's ack is due at once; a silent replay gets its messages again after
ack_timeout_s, then 2x, 4x... capped at 16x; a replay that subscribes again gets everything; the
acks' statuses are counted."""

from __future__ import annotations

import pytest

from fusionrl.core.wire import ACK_HELD, ACK_LOGGED, ACK_REFUSED, ACK_STORED
from fusionrl.replay.ack_window import MAX_BACKOFF, AckWindow

TIMEOUT_S = 5.0


def window(limit: int = 4) -> AckWindow:
    w = AckWindow(limit=limit, ack_timeout_s=TIMEOUT_S, now_s=0.0)
    w.due(now_s=0.0, matched=True)  # a replay subscribes from the start
    return w


def put(w: AckWindow, *seqs: int, now_s: float = 0.0, transitions: int = 10) -> None:
    for seq in seqs:
        w.put(seq, b"m%d" % seq, transitions, now_s=now_s)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"limit": 0, "ack_timeout_s": 1.0}, "unacked_messages=0 must be >= 1"),
        ({"limit": 1, "ack_timeout_s": 0.0}, "ack_timeout_s=0.0 must be > 0"),
    ],
)
def test_bad_settings_are_refused_with_their_value(kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        AckWindow(now_s=0.0, **kwargs)


def test_a_full_window_has_room_again_only_after_an_ack() -> None:
    w = window(limit=2)
    put(w, 0, 1)
    assert not w.has_room() and len(w) == 2 and w.transitions == 20
    w.ack([5], [ACK_LOGGED], now_s=1.0)  # a seq it does not hold frees nothing
    assert not w.has_room()
    w.ack([0], [ACK_LOGGED], now_s=1.0)
    assert w.has_room() and 0 not in w and 1 in w and len(w) == 1


def test_a_message_skipped_by_a_later_ack_is_due_at_once() -> None:
    w = window()
    put(w, 0, 1, 2)
    w.ack([1], [ACK_LOGGED], now_s=0.1)  # 0 was put before 1 and is not acknowledged: lost
    assert w.due(now_s=0.1, matched=True) == [0]
    assert w.resend(0, now_s=0.1) == b"m0"
    # Resent after the ack that skipped it: no longer behind it, not due again at once.
    assert w.due(now_s=0.2, matched=True) == []


def test_a_silent_replay_is_asked_again_with_backoff_up_to_the_cap() -> None:
    w = window()
    put(w, 0)
    sent_s = 0.0
    # Each wait twice the one before, up to MAX_BACKOFF (16) times the timeout.
    for factor in (1, 2, 4, 8, 16, 16, 16):
        due_s = sent_s + TIMEOUT_S * factor
        assert w.due(now_s=due_s - 0.01, matched=True) == [], factor
        assert w.due(now_s=due_s, matched=True) == [0], factor
        assert w.resend(0, now_s=due_s) == b"m0"
        sent_s = due_s
    assert MAX_BACKOFF == 16


def test_a_recent_ack_keeps_waiting_messages_from_being_resent_on_the_timeout() -> None:
    w = window()
    put(w, 0, 1, now_s=0.0)
    w.ack([0], [ACK_LOGGED], now_s=4.0)  # the replay is working, if slowly
    # 1 has waited past the timeout, but the replay spoke 2 s ago: not resent yet.
    assert w.due(now_s=6.0, matched=True) == []
    # Silent for the timeout since its last ack: now it is.
    assert w.due(now_s=4.0 + TIMEOUT_S, matched=True) == [1]


def test_a_replay_that_subscribes_again_gets_everything_once() -> None:
    w = window()
    put(w, 0, 1, 2)
    assert w.due(now_s=0.5, matched=False) == []  # nobody to put to
    assert w.due(now_s=0.6, matched=True) == [0, 1, 2]  # it came back: everything, in order
    for seq in (0, 1, 2):
        w.resend(seq, now_s=0.6)
    assert w.due(now_s=0.7, matched=True) == []  # only on the change, not while it stays
    w.subscriber_gone()  # the Inserter saw it leave while waiting for a subscriber
    assert w.due(now_s=0.8, matched=True) == [0, 1, 2]


def test_a_resend_of_what_was_acknowledged_meanwhile_puts_nothing() -> None:
    w = window()
    put(w, 0)
    assert w.due(now_s=TIMEOUT_S, matched=True) == [0]
    w.ack([0], [ACK_LOGGED], now_s=TIMEOUT_S)
    assert w.resend(0, now_s=TIMEOUT_S) is None


def test_the_acks_statuses_are_counted_once_per_message() -> None:
    w = window(limit=8)
    put(w, 0, 1, 2, 3, transitions=10)
    w.ack([0, 1, 2, 3], [ACK_LOGGED, ACK_STORED, ACK_HELD, ACK_REFUSED], now_s=1.0)
    w.ack([0, 3], [ACK_HELD, ACK_REFUSED], now_s=1.1)  # second acks of resends: ignored
    assert w.counts == {
        "acked_messages": 3,
        "acked_transitions": 30,
        "acked_volatile_messages": 1,
        "acked_held_messages": 1,
        "refused_messages": 1,
        "refused_transitions": 10,
    }
    assert len(w) == 0 and w.transitions == 0
