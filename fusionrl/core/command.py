"""The ``fusion`` command line of this installation, as a child process's argv."""

from __future__ import annotations

import sys

__all__ = ["fusion_argv"]


def fusion_argv(*args: str, python: str = sys.executable) -> list[str]:
    """``python -m fusionrl ARGS...``: the ``fusion`` CLI run by ``python`` (this interpreter
    unless told)."""
    return [python, "-m", "fusionrl", *args]
