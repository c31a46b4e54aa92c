"""The actor's side of acknowledged inserts (docs/replay.md, "Acknowledged inserts"): which
experience messages the replay has not acknowledged yet, which of them are due to be put again,
and what the acks said. Pure: no zenoh, no threads, no clock of its own (the caller passes the
times and whether a replay subscribes); :class:`fusionrl.replay.client.Inserter` holds its lock
around every call and does the puts. The replay's side of the same protocol is
fusionrl/replay/acks.py.

A message is put again:

* at once when an ack arrives for a message put after it: the replay works through one sender's
  messages in order, so this one was lost on the way;
* when the replay has acknowledged nothing for ``ack_timeout_s`` and this message waited that
  long, then after twice, four times... up to :data:`MAX_BACKOFF` times that: a replay busy with
  a snapshot is not flooded with repeats;
* at once, all of them, when a replay subscribes again after none did (a restart).

A full window is a window, not a ring (:meth:`AckWindow.has_room`): the caller waits for acks
rather than give up its oldest message.
"""

from __future__ import annotations

import collections
from collections.abc import Iterable
from dataclasses import dataclass

from fusionrl.core.wire import ACK_HELD, ACK_REFUSED, ACK_STORED

__all__ = ["MAX_BACKOFF", "AckWindow", "Unacked"]

# A silent replay is asked again at ack_timeout_s, then at 2x, 4x... that, at most this often.
MAX_BACKOFF = 16


@dataclass
class Unacked:
    """A message put that the replay has not acknowledged yet."""

    payload: bytes
    transitions: int
    sent_s: float  # the caller's time of the last put
    puts: int = 1
    mark: int = 0  # the window's put counter at its last put (the order of puts)


class AckWindow:
    """At most ``limit`` messages put but not yet acknowledged, keyed by their sequence number.

    The caller records each first put with :meth:`put`, asks :meth:`due` which to put again and
    records each such put with :meth:`resend`, and hands every ack to :meth:`ack`. ``counts``
    holds what the acks said, under the names of the Inserter's stats record.
    """

    def __init__(self, *, limit: int, ack_timeout_s: float, now_s: float) -> None:
        if limit < 1:
            raise ValueError(f"unacked_messages={limit} must be >= 1")
        if ack_timeout_s <= 0:
            raise ValueError(f"ack_timeout_s={ack_timeout_s} must be > 0")
        self.limit = limit
        self.ack_timeout_s = ack_timeout_s
        self._unacked: collections.OrderedDict[int, Unacked] = collections.OrderedDict()
        self._puts = 0  # puts so far, resends included: the order of puts
        self._acked_mark = 0  # the latest put (by mark) that an ack has covered
        self._last_ack_s = now_s
        self._matched = False  # did a replay subscribe at the last look?
        self.counts = {
            "acked_messages": 0,
            "acked_transitions": 0,
            "acked_volatile_messages": 0,
            "acked_held_messages": 0,
            "refused_messages": 0,
            "refused_transitions": 0,
        }

    def __len__(self) -> int:
        return len(self._unacked)

    def __contains__(self, seq: object) -> bool:
        return seq in self._unacked

    @property
    def transitions(self) -> int:
        """Transitions in the unacknowledged messages."""
        return sum(u.transitions for u in self._unacked.values())

    def has_room(self) -> bool:
        """Whether one more message may be put before an ack frees a place."""
        return len(self._unacked) < self.limit

    def put(self, seq: int, payload: bytes, transitions: int, *, now_s: float) -> None:
        """Keep message ``seq`` until acknowledged; call it before the put (the ack may be
        quicker than the return of the put)."""
        self._puts += 1
        self._unacked[seq] = Unacked(payload, transitions, sent_s=now_s, mark=self._puts)

    def subscriber_gone(self) -> None:
        """No replay subscribes now: when one does again, everything is due at once."""
        self._matched = False

    def due(self, *, now_s: float, matched: bool) -> list[int]:
        """The sequence numbers to put again now, oldest first (see the module docstring);
        nothing while no replay subscribes (``matched`` false)."""
        reappeared, self._matched = matched and not self._matched, matched
        if not matched:
            return []
        silent = now_s - self._last_ack_s >= self.ack_timeout_s
        return [
            seq
            for seq, u in self._unacked.items()
            if reappeared
            or u.mark < self._acked_mark
            or (
                silent
                and now_s - u.sent_s >= self.ack_timeout_s * min(2 ** (u.puts - 1), MAX_BACKOFF)
            )
        ]

    def resend(self, seq: int, *, now_s: float) -> bytes | None:
        """Record that ``seq`` is put again now and return its payload; None if an ack came for
        it since :meth:`due` named it (nothing to put)."""
        u = self._unacked.get(seq)
        if u is None:
            return None
        self._puts += 1
        u.mark, u.sent_s, u.puts = self._puts, now_s, u.puts + 1
        return u.payload

    def ack(self, seqs: Iterable[int], statuses: Iterable[int], *, now_s: float) -> None:
        """One ack message of this process's epoch: forget what the replay holds, or refuses for
        good (counted as refused: it will not be stored)."""
        c = self.counts
        self._last_ack_s = now_s
        for seq, status in zip(seqs, statuses, strict=True):
            u = self._unacked.pop(seq, None)
            if u is None:
                continue  # acknowledged already (a resend's second ack)
            self._acked_mark = max(self._acked_mark, u.mark)
            if status == ACK_REFUSED:
                c["refused_messages"] += 1
                c["refused_transitions"] += u.transitions
                continue
            c["acked_messages"] += 1
            c["acked_transitions"] += u.transitions
            c["acked_volatile_messages"] += status == ACK_STORED
            c["acked_held_messages"] += status == ACK_HELD
