"""The control server of `fusion train` and its client: ``control/actors``.

:class:`ActorControl` answers ``control/actors`` for the supervisor (a ``get`` reads the actor
target and who runs; ``?n=3`` sets the target, which the supervisor's loop applies);
:func:`request_actors` is what ``fusion scale actors N`` calls.
"""

from __future__ import annotations

import json
import threading
import time
from typing import Any

from fusionrl.core.config import ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.stats import Members

__all__ = ["ActorControl", "ControlError", "reached", "request_actors"]


class ActorControl:
    """The ``control/actors`` queryable: a ``get`` reads ``{target, running, alive, ids}``; the
    selector parameter ``n=3`` sets the target. The main loop applies it (children start only
    from the main thread: PR_SET_PDEATHSIG follows the thread that forked). ``running`` counts
    actor processes, ``alive`` the actors' liveliness tokens (joined the run)."""

    def __init__(self, initial: int, keys: Keys | None = None, *, max_actors: int) -> None:
        self._lock = threading.Lock()
        self.target = initial
        self.max_actors = max_actors
        self.running_ids: list[str] = []
        # fed by the supervisor's liveliness subscriber (on_alive); without keys nobody joins
        self._members = Members(keys) if keys is not None else None

    def describe(self) -> dict[str, Any]:
        with self._lock:
            return {
                "target": self.target,
                "running": len(self.running_ids),
                "alive": len(self.alive_ids()),
                "ids": list(self.running_ids),
            }

    def set_running(self, ids: list[str]) -> None:
        with self._lock:
            self.running_ids = ids

    def request(self, raw: str | None) -> dict[str, Any]:
        """Apply ``n`` (a string from the selector); raises ValueError naming the bad value."""
        if raw is not None:
            try:
                n = int(raw)
            except ValueError:
                raise ValueError(f"n={raw!r} is not an integer number of actors") from None
            if n < 0:
                raise ValueError(f"n={n}: the number of actors cannot be negative")
            if n > self.max_actors:
                raise ValueError(
                    f"n={n} is above cluster.max_actors={self.max_actors}: this run refuses "
                    "more actors (raise cluster.max_actors in the run's config to allow more)"
                )
            with self._lock:
                self.target = n
        return self.describe()

    def on_query(self, query: Any) -> None:
        try:
            body = self.request(query.parameters.get("n"))
        except ValueError as exc:
            query.reply_err(json.dumps({"error": str(exc)}))
            return
        query.reply(query.key_expr, json.dumps(body))

    def alive_ids(self) -> list[str]:
        """The actors that hold a liveliness token (joined the run)."""
        return [] if self._members is None else self._members.ids("actor")

    def on_alive(self, sample: Any) -> None:
        """Liveliness of ``alive/**``: who has joined the run."""
        if self._members is not None:
            self._members.on_sample(sample)


class ControlError(RuntimeError):
    """``control/actors`` refused a request, or no supervisor answered it."""


def reached(body: dict[str, Any], n: int) -> bool:
    """The target is reached: ``n`` actor processes run and ``n`` actors hold tokens."""
    return body.get("running") == n and body.get("alive") == n


def request_actors(
    zcfg: ZenohConfig, n: int | None, *, wait_s: float = 0.0, timeout_s: float = 5.0
) -> dict[str, Any]:
    """Ask the supervisor of run ``zcfg.run`` for ``n`` actors (None: just read); with
    ``wait_s``, wait until that many actor processes run and hold liveliness tokens
    (:func:`reached`), at most ``wait_s``; the last reading is returned either way.

    While waiting, a reading that times out on a loaded machine is tried again until the
    deadline instead of failing the whole request: the target is already set.
    """
    from fusionrl.core.session import open_session

    keys = Keys(zcfg.run)
    with open_session(zcfg) as session:
        where = ", ".join(zcfg.connect)
        body = _control_get(session, keys, n, timeout_s, where)
        deadline = time.monotonic() + wait_s
        while n is not None and not reached(body, n) and time.monotonic() < deadline:
            time.sleep(0.25)
            remaining = max(0.5, deadline - time.monotonic())
            try:
                body = _control_get(session, keys, None, min(timeout_s, remaining), where)
            except ControlError:
                if time.monotonic() >= deadline:
                    raise
    return body


def _control_get(
    session: Any, keys: Keys, n: int | None, timeout_s: float, where: str = "the router"
) -> dict[str, Any]:
    selector = keys.control_actors + (f"?n={n}" if n is not None else "")
    for reply in session.get(selector, timeout=timeout_s):
        if reply.ok is not None:
            return _control_record(reply.ok.payload.to_bytes(), keys)
        try:
            message = json.loads(reply.err.payload.to_bytes()).get("error", "refused")
        except (ValueError, AttributeError):
            message = "refused"
        raise ControlError(f"{keys.control_actors}: {message}")
    raise ControlError(
        f"no supervisor answered {keys.control_actors} within {timeout_s} s: is a `fusion train "
        f"--run {keys.run}` running behind {where}?"
    )


def _control_record(data: bytes, keys: Keys) -> dict[str, Any]:
    """A reply's ``{target, running, alive, ids}``; anything else, a non-JSON reply included, is
    a :class:`ControlError`, so that `fusion scale` ends with one line, not a traceback
    (tests/unit/test_fuzz_inbound.py fuzzes it)."""
    try:
        body = json.loads(data)
    except ValueError:  # UnicodeDecodeError and JSONDecodeError alike
        body = None
    counts = ("target", "running", "alive")
    if not isinstance(body, dict) or not all(type(body.get(k)) is int for k in counts):
        raise ControlError(f"{keys.control_actors}: not a control record: {data[:80]!r}")
    return body
