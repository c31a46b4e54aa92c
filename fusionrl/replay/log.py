"""The append-only log of accepted experience between snapshots (docs/replay.md, "Snapshots,
the log and what a crash can lose").

Like Redis' AOF next to its RDB snapshots: every message the table accepts is appended, as the
validated wire bytes it arrived in (fusionrl/core/wire.py; never pickle), to a segment file
``log-<tail:016d>.bin`` in ``snapshot_dir``, *before* it is stored. ``tail`` is the table's
transition count when the segment began; a segment begins at every start and just before every
snapshot, so a snapshot of tail T plus the segments of base >= T hold everything accepted.
A record is ``<u32 length><u32 crc32>`` then the payload.

Durability (``log_fsync_period_s``, Redis' ``appendfsync everysec`` at 1 s): each record is
handed to the kernel with one ``write`` before the message is stored, so a SIGKILL of the
replay at any moment loses nothing it accepted. The file is fsynced at most every
``log_fsync_period_s`` (0: after every record), so a power cut or a kernel crash loses at most
the records written since the last fsync (``replay/log_unsynced_messages`` says how many are
at risk now). A record cut by a crash is dropped at the next start and counted
(``replay/log_torn_records``); the segment is truncated to its last whole record.

Segments are deleted when every complete snapshot kept is newer than them (a fallback to the
older snapshot still finds the records after it).
"""

from __future__ import annotations

import os
import struct
import time
import zlib
from collections.abc import Iterator
from pathlib import Path

from fusionrl.core.fileio import fsync_path

__all__ = ["IngestLog", "read_segment", "segments"]

_PREFIX = "log-"
_SUFFIX = ".bin"
_RECORD = struct.Struct("<II")  # payload length, crc32 of the payload


def segments(directory: str | Path) -> list[tuple[int, Path]]:
    """(base tail, path) of every segment, oldest first."""
    root = Path(directory)
    if not root.is_dir():
        return []
    out = []
    for p in root.iterdir():
        name = p.name
        if name.startswith(_PREFIX) and name.endswith(_SUFFIX):
            digits = name[len(_PREFIX) : -len(_SUFFIX)]
            if digits.isdigit():
                out.append((int(digits), p))
    return sorted(out)


def read_segment(path: Path) -> tuple[list[bytes], int, bool]:
    """The whole records of a segment, the byte length they span, and whether a torn (cut or
    corrupt) record followed them."""
    data = path.read_bytes()
    records: list[bytes] = []
    at = 0
    while at < len(data):
        if len(data) - at < _RECORD.size:
            return records, at, True
        n, crc = _RECORD.unpack_from(data, at)
        start = at + _RECORD.size
        payload = data[start : start + n]
        if len(payload) != n or zlib.crc32(payload) != crc:
            return records, at, True
        records.append(payload)
        at = start + n
    return records, at, False


class IngestLog:
    """Appends accepted messages; rotates at snapshots; fsyncs on its period."""

    def __init__(self, directory: str | Path, *, fsync_period_s: float) -> None:
        self.root = Path(directory)
        self.root.mkdir(parents=True, exist_ok=True)
        self.fsync_period_s = fsync_period_s
        self._fd: int | None = None
        self._path: Path | None = None
        self._last_fsync = time.monotonic()
        self.unsynced_messages = 0
        self.appended_messages = 0
        self.torn_records = 0
        self.replayed_messages = 0

    # ---- recovery ---------------------------------------------------------------------------
    def recover(self, since_tail: int) -> Iterator[bytes]:
        """Every record of the segments that begin at or after ``since_tail`` (the restored
        snapshot's tail), oldest first; a torn tail is dropped, counted and cut off the file."""
        for base, path in segments(self.root):
            if base < since_tail:
                continue
            records, good, torn = read_segment(path)
            if torn:
                self.torn_records += 1
                os.truncate(path, good)
            for payload in records:
                self.replayed_messages += 1
                yield payload

    # ---- appending ----------------------------------------------------------------------------
    def start_segment(self, tail: int) -> None:
        """Close the current segment (fsynced) and begin ``log-<tail>``."""
        self.close()
        self._path = self.root / f"{_PREFIX}{tail:016d}{_SUFFIX}"
        self._fd = os.open(self._path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        fsync_path(self.root)  # the new name survives a power cut too

    def append(self, payload: bytes) -> None:
        """One record, handed to the kernel at once (a process kill cannot lose it)."""
        if self._fd is None:
            raise RuntimeError("IngestLog.append before start_segment")
        record = _RECORD.pack(len(payload), zlib.crc32(payload)) + payload
        view = memoryview(record)
        while view:
            view = view[os.write(self._fd, view) :]
        self.appended_messages += 1
        self.unsynced_messages += 1
        if self.fsync_period_s <= 0:
            self.sync()

    def sync_if_due(self) -> None:
        if self.unsynced_messages and time.monotonic() - self._last_fsync >= self.fsync_period_s:
            self.sync()

    def sync(self) -> None:
        if self._fd is not None and self.unsynced_messages:
            os.fsync(self._fd)
        self.unsynced_messages = 0
        self._last_fsync = time.monotonic()

    def prune(self, keep_from_tail: int) -> None:
        """Delete segments that begin before ``keep_from_tail`` (the oldest kept snapshot's)."""
        for base, path in segments(self.root):
            if base < keep_from_tail and path != self._path:
                path.unlink(missing_ok=True)

    def bytes_on_disk(self) -> int:
        return sum(p.stat().st_size for _, p in segments(self.root) if p.exists())

    def close(self) -> None:
        if self._fd is not None:
            self.sync()
            os.close(self._fd)
            self._fd = None
