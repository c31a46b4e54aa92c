"""`fusion monitor`: who is alive and how each role is doing, from ``stats/**`` and ``alive/**``.

It only reads: liveliness tokens (with history, so members that joined before the monitor are
reported) and the ~1 Hz stats records (fusionrl/core/stats.py). It works against any router
endpoint, local or remote. :func:`collect_once` returns one snapshot for scripts (``--once
--json``); :func:`run_live` draws a rich table until Ctrl-C. The stats keys are defined in
docs/stats.md.
"""

from __future__ import annotations

import json
import threading
import time
from typing import Any

from rich import box
from rich.console import Group
from rich.table import Table

from fusionrl.core.config import ZenohConfig
from fusionrl.core.keys import Keys

__all__ = ["ClusterView", "collect_once", "render", "run_live"]

# A member whose liveliness token went away stays listed (as gone) this long.
GONE_KEEP_S = 10.0

# Columns of the live table: (header, candidate stats keys, format). The first key present wins,
# so a renamed key needs one edit here.
REPLAY_COLUMNS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("size", ("replay/size",), "{:,.0f}"),
    ("capacity", ("replay/capacity",), "{:,.0f}"),
    ("in/s", ("replay/inserts_per_s",), "{:,.0f}"),
    ("out/s", ("replay/samples_per_s",), "{:,.0f}"),
    ("rejects", ("replay/rejects",), "total"),
    ("lost", ("replay/lost_batches",), "total"),
    ("rss", ("replay/resident_bytes", "replay/table_bytes"), "bytes"),
)
LEARNER_COLUMNS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("steps", ("learner/learner_steps",), "{:,.0f}"),
    ("updates/s", ("learner/updates_per_s",), "{:,.1f}"),
    ("loss", ("learner/loss",), "{:.4f}"),
    ("avg max Q", ("learner/avg_max_q",), "{:.3f}"),
    ("version", ("learner/weights_version",), "{:.0f}"),
    ("ckpt age s", ("learner/checkpoint_age_s",), "{:,.0f}"),
)
ACTOR_COLUMNS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("env/s", ("actor/env_steps_per_s",), "{:,.0f}"),
    ("episodes", ("actor/episodes",), "{:,.0f}"),
    ("return", ("actor/mean_return",), "{:.1f}"),
    ("succ", ("actor/success_rate",), "{:.0%}"),
    ("eps", ("actor/epsilon",), "{:.3f}"),
    ("ver", ("actor/weights_version",), "{:.0f}"),
    ("lag", ("actor/policy_lag",), "{:.0f}"),
    ("sensors%", ("actor/sensor_present",), "sensors"),
)
EVALUATOR_COLUMNS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("at step", ("evaluator/learner_step",), "{:,.0f}"),
    ("grips", ("evaluator/success_rate",), "{:.0%}"),
    ("within 10 cm", ("evaluator/within_10cm",), "{:.0%}"),
    ("median return", ("evaluator/median_return",), "{:.1f}"),
    ("score", ("evaluator/normalised_score",), "{:.2f}"),
    ("starts", ("evaluator/episodes",), "{:.0f}"),
)


class ClusterView:
    """The newest stats record and the liveliness of every member of one run (thread-safe)."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        self._lock = threading.Lock()
        self._stats: dict[tuple[str, str], tuple[float, dict[str, Any]]] = {}
        self._alive: set[tuple[str, str]] = set()
        self._gone: dict[tuple[str, str], float] = {}

    def on_stats(self, sample: Any) -> None:
        try:
            member = self.keys.parse_role_id(str(sample.key_expr))
            record = json.loads(sample.payload.to_bytes())
        except (ValueError, UnicodeDecodeError):
            return
        if isinstance(record, dict):
            with self._lock:
                self._stats[member] = (time.monotonic(), record)

    def on_alive(self, sample: Any) -> None:
        import zenoh

        try:
            member = self.keys.parse_role_id(str(sample.key_expr))
        except ValueError:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._alive.discard(member)
                self._gone[member] = time.monotonic()
            else:
                self._alive.add(member)
                self._gone.pop(member, None)

    def complete(self) -> bool:
        """At least one member is alive and every live member has sent a stats record."""
        with self._lock:
            return bool(self._alive) and all(m in self._stats for m in self._alive)

    def snapshot(self) -> dict[str, Any]:
        """``{"run", "time_s", "roles": {role: {id: {"alive", "age_s", "stats"}}}}``."""
        now = time.monotonic()
        roles: dict[str, dict[str, Any]] = {}
        with self._lock:
            for member, gone_at in list(self._gone.items()):
                if now - gone_at > GONE_KEEP_S:
                    del self._gone[member]
                    self._stats.pop(member, None)
            members = self._alive | set(self._gone) | set(self._stats)
            for role, ident in sorted(members):
                seen = self._stats.get((role, ident))
                roles.setdefault(role, {})[ident] = {
                    "alive": (role, ident) in self._alive,
                    "age_s": round(now - seen[0], 2) if seen else None,
                    "stats": dict(seen[1]) if seen else {},
                }
        return {"run": self.keys.run, "time_s": time.time(), "roles": roles}


def _subscribe(session: Any, view: ClusterView) -> list[Any]:
    return [
        session.liveliness().declare_subscriber(view.keys.alive_all, view.on_alive, history=True),
        session.declare_subscriber(view.keys.stats_all, view.on_stats),
    ]


def collect_once(zenoh_cfg: ZenohConfig, *, timeout_s: float = 5.0) -> dict[str, Any]:
    """One snapshot: waits up to ``timeout_s`` for a stats record of every live member."""
    from fusionrl.core.session import open_session

    view = ClusterView(Keys(zenoh_cfg.run))
    with open_session(zenoh_cfg) as session:
        subs = _subscribe(session, view)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not view.complete():
            time.sleep(0.05)
        for sub in subs:
            sub.undeclare()
    snap = view.snapshot()
    snap["complete"] = view.complete()
    return snap


def _fmt(record: dict[str, Any], candidates: tuple[str, ...], fmt: str) -> str:
    for key in candidates:
        if key in record and record[key] is not None:
            value = record[key]
            try:
                if fmt == "total":  # a dict of counts (by reason, by sender): their sum
                    total = sum(value.values()) if isinstance(value, dict) else value
                    return f"{float(total):,.0f}"
                if fmt == "bytes":
                    return f"{float(value) / 2**20:,.0f}M"
                if fmt == "sensors":
                    if isinstance(value, list):
                        return "/".join(f"{100 * float(v):.0f}" for v in value)
                    return f"{float(value):.0%}"
                return fmt.format(float(value))
            except (TypeError, ValueError):
                return str(value)
    return "-"


def _table(title: str, members: dict[str, Any], columns: Any) -> Table:
    table = Table(title=title, title_justify="left", box=box.SIMPLE_HEAD, padding=(0, 1))
    table.add_column("id", no_wrap=True)
    table.add_column("up", no_wrap=True)
    for header, _, _ in columns:
        table.add_column(header, justify="right", no_wrap=True)
    for ident, member in sorted(members.items()):
        alive = "[green]yes[/]" if member["alive"] else "[red]no[/]"
        cells = [_fmt(member["stats"], keys, fmt) for _, keys, fmt in columns]
        table.add_row(ident, alive, *cells, style=None if member["alive"] else "dim")
    return table


def render(snapshot: dict[str, Any]) -> Group:
    """The live table: replay, learner, and one row per actor."""
    roles = snapshot["roles"]
    parts: list[Any] = [
        _table("replay", roles.get("replay", {}), REPLAY_COLUMNS),
        _table("learner", roles.get("learner", {}), LEARNER_COLUMNS),
        _table("actors", roles.get("actor", {}), ACTOR_COLUMNS),
    ]
    if roles.get("evaluator"):  # learning curve: the newest greedy evaluation
        parts.append(_table("evaluator", roles["evaluator"], EVALUATOR_COLUMNS))
    others = sorted(r for r in roles if r not in ("replay", "learner", "actor", "evaluator"))
    if others:
        parts.append(
            "other members: " + ", ".join(f"{r}/{i}" for r in others for i in sorted(roles[r]))
        )
    return Group(*parts)


def run_live(
    zenoh_cfg: ZenohConfig, *, refresh_s: float = 1.0, stop: threading.Event | None = None
) -> None:
    """Redraw the table every ``refresh_s`` until Ctrl-C (or ``stop``)."""
    from rich.live import Live

    from fusionrl.core.session import open_session

    stop = stop or threading.Event()
    view = ClusterView(Keys(zenoh_cfg.run))
    with open_session(zenoh_cfg) as session:
        subs = _subscribe(session, view)
        try:
            with Live(render(view.snapshot()), refresh_per_second=4) as live:
                while not stop.wait(refresh_s):
                    live.update(render(view.snapshot()))
        except KeyboardInterrupt:
            pass
        finally:
            for sub in subs:
                sub.undeclare()
