"""The one error of evaluation: a bad input (configurations, sensor set, policy, record)."""

from __future__ import annotations


class EvalError(ValueError):
    """A bad evaluation input (configurations, sensor set, policy); the message names it."""
