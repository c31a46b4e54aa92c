"""Writing files so that a crash leaves the old version or the new one, never half of either.

One temporary-name scheme for the whole project: ``.<name>.tmp-<pid>`` beside the target, in
the same folder (so the final ``rename`` never crosses a file system).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "fsync_path",
    "replace_folder",
    "temp_sibling",
]


def temp_sibling(path: str | Path) -> Path:
    """The temporary name of ``path`` while it is being written: ``.<name>.tmp-<pid>``."""
    p = Path(path)
    return p.with_name(f".{p.name}.tmp-{os.getpid()}")


def fsync_path(path: str | Path) -> None:
    """fsync a file or a folder (a folder's fsync makes a rename in it durable)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | Path, data: bytes, *, durable: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically: a temporary sibling, then ``os.replace``.

    ``durable``: fsync the file before the rename and the folder after it, so the new version
    survives a power cut too (a process crash alone never shows a half-written file either way).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_sibling(target)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if durable:
        fsync_path(target.parent)
    return target


def atomic_write_text(path: str | Path, text: str, *, durable: bool = True) -> Path:
    """:func:`atomic_write_bytes` of ``text`` in UTF-8."""
    return atomic_write_bytes(path, text.encode("utf-8"), durable=durable)


def replace_folder(tmp: Path, final: Path) -> None:
    """Rename a completely written (and fsynced) folder ``tmp`` to ``final``, durably."""
    if final.exists():  # the same name written twice: the newer one wins
        shutil.rmtree(final)
    os.rename(tmp, final)
    fsync_path(final.parent)
