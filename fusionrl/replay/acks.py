"""What the replay tells each actor process about its experience (docs/replay.md,
"Acknowledged inserts"). Pure: the service puts the messages.

Each experience message that decodes and passes the plausibility checks gets one status:

* ``ACK_LOGGED``: accepted and appended to the log (fusionrl/replay/log.py) before it entered the
table:
  a kill of the replay cannot lose it (a power cut can, until the next fsync);
* ``ACK_STORED``: accepted, in memory only (no log configured, or the append failed);
* ``ACK_HELD``: a duplicate inside the sequence window, so the replay already holds it (a
  resend whose first ack was lost or slow, or a resend after a replay restart that the log
  restored);
* ``ACK_REFUSED``: older than the window or a suspect jump: it will never be stored, so the
  actor stops resending it (and counts it lost).

A message that fails validation, or whose key does not name its sender, gets no ack: nothing in
it can be trusted, including whom to answer. The acks of one drain round are sent as one message
per (actor, epoch).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from fusionrl.core.wire import ACK_HELD, ACK_LOGGED, ACK_REFUSED, ACK_STORED, Acks
from fusionrl.replay.sequence import Verdict

__all__ = ["AckBook", "ack_status"]

_STATUS_NAMES = {
    ACK_LOGGED: "logged",
    ACK_STORED: "stored",
    ACK_HELD: "held",
    ACK_REFUSED: "refused",
}


def ack_status(verdict: Verdict, *, logged: bool) -> int:
    """The ack status of a message the sequence window judged ``verdict``."""
    if verdict == "duplicate":
        return ACK_HELD
    if verdict in ("stale", "suspect"):
        return ACK_REFUSED
    return ACK_LOGGED if logged else ACK_STORED


class AckBook:
    """Acks collected during one drain round, and the totals for the stats record."""

    def __init__(self) -> None:
        self._pending: dict[tuple[str, int], list[tuple[int, int]]] = {}
        self.messages_sent = 0  # ack messages put
        self.send_errors = 0  # ack puts that raised (the actor resends, the repeat is HELD)
        self.acked = dict.fromkeys(_STATUS_NAMES.values(), 0)  # experience messages, by status
        self.acked_transitions = 0  # of messages acked LOGGED or STORED: accepted here

    def add(self, sender: str, epoch: int, seq: int, status: int, *, transitions: int) -> None:
        self._pending.setdefault((sender, epoch), []).append((seq, status))
        self.acked[_STATUS_NAMES[status]] += 1
        if status in (ACK_LOGGED, ACK_STORED):
            self.acked_transitions += transitions

    def take(self) -> Iterator[tuple[str, int, Acks]]:
        """(sender, epoch, acks) of everything collected since the last call."""
        pending, self._pending = self._pending, {}
        for (sender, epoch), items in pending.items():
            seq = np.array([s for s, _ in items], dtype=np.uint64)
            status = np.array([st for _, st in items], dtype=np.uint8)
            yield sender, epoch, Acks(seq, status)

    def stats(self) -> dict[str, object]:
        return {
            "replay/ack_messages_sent": self.messages_sent,
            "replay/ack_send_errors": self.send_errors,
            "replay/acked_messages": dict(self.acked),
            "replay/acked_transitions": self.acked_transitions,
        }
