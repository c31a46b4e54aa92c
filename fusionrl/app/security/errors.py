"""The one error of the security tooling."""

from __future__ import annotations

__all__ = ["SecurityError"]


class SecurityError(ValueError):
    """A missing or unusable credential or certificate; the message names it."""
