"""Atomic snapshots of the table: raw ``.npy`` arrays plus a JSON header, never pickle.

A snapshot is a directory ``snapshot-<tail:016d>`` holding one ``.npy`` file per array (``np.save``;
loaded back with ``allow_pickle=False`` semantics by reading the raw bytes into the preallocated
arrays), ``meta.json`` (counters and geometry) and, written last, the empty completion marker
``COMPLETE``. It is written under a temporary name (``.<name>.tmp-<pid>``,
:func:`fusionrl.core.fileio.temp_sibling`), fsynced, then renamed: a crash at any point leaves
either the previous complete snapshot or a temporary folder that the next start deletes.
:func:`restore_latest` takes the newest snapshot with its marker whose header matches the table's
geometry, and falls back to older ones if a file is damaged.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from fusionrl.core.fileio import fsync_path, replace_folder, temp_sibling
from fusionrl.replay.storage import OPTIONAL_FIELDS, TRANSITION_FIELDS, Storage

# 2: the bootstrap_steps field; a format-1 snapshot (one-step transitions) loads with k = 1.
# Optional fields added since (demo, can_robot_*, prev_action, next_prev_action) need no new
# format: a snapshot without a field's file loads its OPTIONAL_FIELDS default, and an older build
# ignores the files and meta keys it does not know.
SNAPSHOT_FORMAT = 2
_READABLE_FORMATS = (1, 2)
MARKER = "COMPLETE"
_PREFIX = "snapshot-"


class SnapshotError(RuntimeError):
    """A snapshot that cannot be used (damaged, or a different table geometry)."""


class SnapshotMismatch(SnapshotError):
    """A complete snapshot of a table with another geometry: refuse to start over it."""


def _arrays(storage: Storage) -> dict[str, np.ndarray]:
    """The arrays a snapshot holds, cut to the part ever written (a young table is small)."""
    rows = min(storage.rows_allocated, storage.obs_rows)
    slots = min(storage.tail, storage.capacity)
    out = {
        "scans_mm": storage.scans_mm[:rows],
        "present": storage.present[:rows],
        "row_last_ref": storage.row_last_ref[:rows],
        "obs_row": storage.obs_row[:slots],
        "next_row": storage.next_row[:slots],
    }
    out.update({name: storage.fields[name][:slots] for name, _ in TRANSITION_FIELDS})
    return out


def write_snapshot(
    storage: Storage, directory: str | Path, *, extra: dict[str, Any] | None = None, keep: int = 2
) -> tuple[Path, float]:
    """Write a complete snapshot of ``storage`` into ``directory``; returns (path, seconds)."""
    t0 = time.perf_counter()
    root = Path(directory)
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"{_PREFIX}{storage.tail:016d}"
    tmp = temp_sibling(final)
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    sizes = {}
    for name, arr in _arrays(storage).items():
        with open(tmp / f"{name}.npy", "wb") as f:
            np.save(f, arr, allow_pickle=False)
            f.flush()
            os.fsync(f.fileno())
        sizes[name] = int(arr.shape[0])
    meta = {
        "format": SNAPSHOT_FORMAT,
        "capacity": storage.capacity,
        "obs_rows": storage.obs_rows,
        "link_window_rows": storage.link_window_rows,
        "sensors": storage.sensors,
        "beams": storage.beams,
        "head": storage.head,
        "tail": storage.tail,
        "rows_allocated": storage.rows_allocated,
        "evicted_for_rows": storage.evicted_for_rows,
        # PREV_NONE is also a stored value, so whether samples carry prev_action is recorded
        "has_prev_action": storage.has_prev_action,
        "lengths": sizes,
        "written_unix_s": time.time(),
        "extra": extra or {},
    }
    (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
    with open(tmp / MARKER, "wb") as f:
        os.fsync(f.fileno())
    fsync_path(tmp)
    replace_folder(tmp, final)  # the same tail snapshotted twice: the newer one wins
    _prune(root, keep)
    return final, time.perf_counter() - t0


def complete_snapshots(directory: str | Path) -> list[Path]:
    """Complete snapshots in ``directory``, newest first."""
    root = Path(directory)
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir() if p.name.startswith(_PREFIX) and (p / MARKER).is_file()]
    return sorted(found, key=lambda p: p.name, reverse=True)


def _prune(root: Path, keep: int) -> None:
    for old in complete_snapshots(root)[keep:]:
        shutil.rmtree(old, ignore_errors=True)
    for p in root.iterdir():  # incomplete leftovers of this or a crashed writer
        if p.name.startswith(_PREFIX) and not (p / MARKER).is_file():
            shutil.rmtree(p, ignore_errors=True)


def clean_temporaries(directory: str | Path) -> int:
    """Delete temporary folders (``.<name>.tmp-<pid>``) left by a writer that crashed; returns
    how many."""
    root = Path(directory)
    if not root.is_dir():
        return 0
    gone = 0
    for p in root.iterdir():
        if p.name.startswith(".") and ".tmp-" in p.name:
            shutil.rmtree(p, ignore_errors=True)
            gone += 1
    return gone


def _read_into(path: Path, out: np.ndarray) -> None:
    """Read a ``.npy`` file's raw data straight into ``out`` (no second copy, no pickle)."""
    with open(path, "rb") as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        else:
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        if dtype.hasobject:
            raise SnapshotError(f"{path} holds Python objects; refusing to load it")
        if tuple(shape) != out.shape or dtype != out.dtype or fortran:
            raise SnapshotError(f"{path}: {shape} {dtype}, expected {out.shape} {out.dtype}")
        if not out.flags.c_contiguous:  # reshape would copy, and we would read into the copy
            raise SnapshotError(f"{path}: target array is not contiguous")
        got = f.readinto(memoryview(out.reshape(-1).view(np.uint8)))  # type: ignore[arg-type]
        if got != out.nbytes:
            raise SnapshotError(f"{path} is truncated: {got} of {out.nbytes} bytes")


def load_snapshot(path: str | Path, storage: Storage) -> dict[str, Any]:
    """Load one snapshot into ``storage`` (same geometry); returns its ``meta``."""
    path = Path(path)
    try:
        meta = json.loads((path / "meta.json").read_text())
    except (OSError, ValueError) as exc:
        raise SnapshotError(f"{path}/meta.json unreadable: {exc}") from exc
    geometry = ("capacity", "obs_rows", "link_window_rows", "sensors", "beams")
    if meta.get("format") not in _READABLE_FORMATS:
        raise SnapshotError(
            f"{path}: format {meta.get('format')}, this build reads {_READABLE_FORMATS}"
        )
    mismatch = [
        f"{k}={meta.get(k)} (table: {getattr(storage, k)})"
        for k in geometry
        if meta.get(k) != getattr(storage, k)
    ]
    if mismatch:
        raise SnapshotMismatch(f"{path} has another table geometry: {', '.join(mismatch)}")
    for name, arr in _arrays_full(storage).items():
        if name == "bootstrap_steps" and meta["format"] == 1:
            arr.fill(1)  # format 1 held one-step transitions only
            continue
        if name in OPTIONAL_FIELDS and name not in meta["lengths"]:
            arr.fill(OPTIONAL_FIELDS[name])  # a snapshot from before the field was stored
            continue
        n = int(meta["lengths"][name])
        _read_into(path / f"{name}.npy", arr[:n])
    storage.head = int(meta["head"])
    storage.tail = int(meta["tail"])
    storage.rows_allocated = int(meta["rows_allocated"])
    storage.evicted_for_rows = int(meta.get("evicted_for_rows", 0))
    storage.has_demos = bool(storage.fields["demo"].any())
    storage.has_privileged = bool((~np.isnan(storage.fields["can_robot_x"])).any())
    storage.has_prev_action = bool(meta.get("has_prev_action", False))  # absent: older snapshot
    return meta


def _arrays_full(storage: Storage) -> dict[str, np.ndarray]:
    out = {
        "scans_mm": storage.scans_mm,
        "present": storage.present,
        "row_last_ref": storage.row_last_ref,
        "obs_row": storage.obs_row,
        "next_row": storage.next_row,
    }
    out.update({name: storage.fields[name] for name, _ in TRANSITION_FIELDS})
    return out


def restore_latest(
    directory: str | Path, storage: Storage
) -> tuple[Path | None, dict[str, Any], list[str]]:
    """Restore the newest usable snapshot. Returns (path or None, meta, problems skipped).

    A damaged snapshot is skipped (its problem is returned) and renamed ``damaged-<name>``, kept
    for a look but no longer complete: counted among the ``keep`` newest it would push out the
    good older one and, with it, the log since then (``scripts/chaos.sh`` damages one). One of
    another geometry raises :class:`SnapshotMismatch`, because starting empty over it would silently
    drop the data.
    """
    clean_temporaries(directory)
    problems: list[str] = []
    for path in complete_snapshots(directory):
        try:
            return path, load_snapshot(path, storage), problems
        except SnapshotMismatch:
            raise
        except (SnapshotError, OSError, KeyError, ValueError) as exc:
            problems.append(f"{exc} (renamed damaged-{path.name})")
            with contextlib.suppress(OSError):
                path.rename(path.with_name(f"damaged-{path.name}"))
            storage.head = storage.tail = storage.rows_allocated = 0
            storage.row_last_ref.fill(-1)
    return None, {}, problems
