"""Per-sender sequence accounting that one forged or repeated message cannot poison.

Every experience message carries the sender's ``seq`` (0, 1, 2, ... per process) and ``epoch``
(a random u64 chosen when the process starts, :class:`fusionrl.replay.client.Inserter`). For each
(sender, epoch) the replay keeps the highest seq seen and the set of seqs it has not seen inside
a window of the last ``window`` numbers:

* a seq inside the window that was already seen is a **duplicate**, whatever its position (not
  only a repeat of the newest): dropped, ``rejects.duplicate``;
* a seq inside the window not seen yet is **late**: stored, and taken back off the lost count;
* a seq older than the window (or than the first seen, when the replay met the sender mid-way)
  cannot be told from a duplicate: dropped, ``rejects.stale_seq``;
* a seq up to ``window`` past the highest is new; the numbers skipped are **lost**;
* a seq more than ``window`` past the highest is **suspect** (one message with seq 2^63 must not
  count 10^19 lost batches): dropped, ``rejects.suspect_seq``, the baseline unchanged. Only if
  the very next message continues from it (seq + 1) does the sender resynchronise there
  (``seq_resyncs``), the suspect message counted lost;
* a new epoch is a **restart** of that sender (``actor_restarts``), counted from seq 0; seq 0 is
  no longer special. The last ``EPOCHS_KEPT`` epochs of a sender are tracked apart, so a message
  under a forged epoch cannot reset the real process's accounting.

The state is plain JSON (:meth:`SenderTrack.to_json`), saved in every snapshot and in the log
(fusionrl/replay/log.py) so that baselines survive a replay restart.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

__all__ = ["EPOCHS_KEPT", "REJECTED", "EpochTrack", "SenderTrack", "Verdict"]

EPOCHS_KEPT = 4
Verdict = Literal["new", "next", "gap", "late", "duplicate", "stale", "suspect", "resync"]
REJECTED: dict[str, str] = {
    "duplicate": "duplicate",
    "stale": "stale_seq",
    "suspect": "suspect_seq",
}


@dataclass
class EpochTrack:
    floor: int  # lowest seq accounted for in this epoch
    high: int  # highest seq accepted
    missing: set[int] = field(default_factory=set)  # not yet seen, inside the window
    pending_jump: int | None = None  # a suspect seq; confirmed if seq + 1 follows


@dataclass
class SenderTrack:
    """Counters of one sender over all its epochs, and the window of each recent epoch."""

    lost_batches: int = 0
    duplicate_batches: int = 0
    late_batches: int = 0
    stale_batches: int = 0
    suspect_messages: int = 0
    seq_resyncs: int = 0
    restarts: int = 0
    inserted_transitions: int = 0
    epochs: dict[int, EpochTrack] = field(default_factory=dict)  # oldest first
    pending_epoch: tuple[int, int] | None = None  # a suspect (epoch, seq) of a new epoch

    def admit(self, epoch: int, seq: int, *, window: int) -> Verdict:
        """Account for message (epoch, seq); the verdict says whether to store it."""
        track = self.epochs.get(epoch)
        if track is None:
            return self._new_epoch(epoch, seq, window=window)
        self.epochs[epoch] = self.epochs.pop(epoch)  # most recently used last
        if seq > track.high + window:
            if track.pending_jump is not None and seq == track.pending_jump + 1:
                self.seq_resyncs += 1
                self.lost_batches += 1  # the suspect message was real, and was dropped
                track.floor, track.high, track.missing = seq, seq, set()
                track.pending_jump = None
                return "resync"
            track.pending_jump = seq
            self.suspect_messages += 1
            return "suspect"
        track.pending_jump = None
        lowest = max(track.floor, track.high - window + 1)
        if seq > track.high:
            gap = seq - track.high - 1
            track.missing.update(range(track.high + 1, seq))
            track.high = seq
            cut = seq - window + 1
            if track.missing and min(track.missing) < cut:
                track.missing = {s for s in track.missing if s >= cut}
            self.lost_batches += gap
            return "gap" if gap else "next"
        if seq < lowest:
            self.stale_batches += 1
            return "stale"
        if seq in track.missing:
            track.missing.discard(seq)
            self.late_batches += 1
            self.lost_batches -= 1
            return "late"
        self.duplicate_batches += 1
        return "duplicate"

    def _new_epoch(self, epoch: int, seq: int, *, window: int) -> Verdict:
        known = bool(self.epochs)
        verdict: Verdict = "new"
        if known and seq > window:  # a restarted process counts from 0: suspect, unless the
            if self.pending_epoch != (epoch, seq - 1):  # next message continues from it
                self.pending_epoch = (epoch, seq)
                self.suspect_messages += 1
                return "suspect"
            self.seq_resyncs += 1
            self.lost_batches += 1  # the suspect message was real, and was dropped
            verdict, known = "resync", False  # counted from here, like a sender met mid-way
        self.pending_epoch = None
        if self.epochs:
            self.restarts += 1
        # A restart is counted from seq 0; a sender met for the first time (the replay started
        # after it, without its baseline) from wherever it is.
        floor = 0 if known else seq
        self.epochs[epoch] = EpochTrack(floor=floor, high=seq, missing=set(range(floor, seq)))
        self.lost_batches += seq - floor
        while len(self.epochs) > EPOCHS_KEPT:
            self.epochs.pop(next(iter(self.epochs)))
        return verdict

    # ---- persistence ----------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        return {
            "lost_batches": self.lost_batches,
            "duplicate_batches": self.duplicate_batches,
            "late_batches": self.late_batches,
            "stale_batches": self.stale_batches,
            "suspect_messages": self.suspect_messages,
            "seq_resyncs": self.seq_resyncs,
            "restarts": self.restarts,
            "inserted_transitions": self.inserted_transitions,
            "epochs": [
                [str(e), t.floor, t.high, sorted(t.missing)] for e, t in self.epochs.items()
            ],
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> SenderTrack:
        counts = {k: int(v) for k, v in d.items() if k != "epochs"}
        track = cls(**counts)  # type: ignore[arg-type]  # the int counters only; no pending
        for e, floor, high, missing in d.get("epochs", []):
            track.epochs[int(e)] = EpochTrack(int(floor), int(high), {int(s) for s in missing})
        return track
