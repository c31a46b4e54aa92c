"""The sweep's progress: each job's state, printed as it changes and kept in ``sweep.json``."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from fusionrl.app.sweep.plan import Job, SweepPlan, plan_doc

__all__ = ["Progress"]


class Progress:
    """The sweep's state, printed as it changes and kept in ``sweep.json``."""

    def __init__(
        self,
        plan: SweepPlan,
        jobs: Sequence[Job],
        say: Callable[[str], None],
        on_done: Callable[[int, int], None] | None = None,
    ) -> None:
        """``on_done(done, total)`` after every update: the jobs done (or skipped) of those
        planned, for a progress bar."""
        self.plan, self.jobs, self._say, self._on_done = plan, jobs, say, on_done
        self.t0 = time.monotonic()
        self.lock = threading.Lock()
        self.path = plan.out / "sweep.json"
        doc = self._read()
        old: dict[str, dict[str, Any]] = doc.get("jobs", {})
        # the jobs of earlier runs of the sweep that this one does not plan keep their entries
        self.state: dict[str, dict[str, Any]] = {
            **old,
            **{
                j.run: old.get(j.run, {"model": j.model, "seed": j.seed, "state": "pending"})
                for j in jobs
            },
        }
        self.runs = {j.run for j in jobs}
        self.plan_doc = plan_doc(plan)
        for key in ("models", "seeds"):  # every model and seed the folder's jobs cover
            before = doc.get("plan", {}).get(key, [])
            self.plan_doc[key] = [*before, *(v for v in self.plan_doc[key] if v not in before)]

    def _read(self) -> dict[str, Any]:
        try:
            doc = json.loads(self.path.read_text())
        except (OSError, json.JSONDecodeError):
            return {}
        if not isinstance(doc, dict) or not isinstance(doc.get("jobs", {}), dict):
            return {}
        return doc

    def say(self, message: str) -> None:
        self._say(message)

    def restart(self, job: Job) -> None:
        """A job trained again from nothing: its seconds so far move to ``replaced_*`` (what the
        sweep spent on runs it no longer has), so its own count only this run's."""
        with self.lock:
            entry = self.state[job.run]
            for k in [k for k in entry if k.endswith("_s") and not k.startswith("replaced_")]:
                entry[f"replaced_{k}"] = round(entry.get(f"replaced_{k}", 0.0) + entry.pop(k), 1)

    def update(self, job: Job, message: str | None = None, **fields: Any) -> None:
        from fusionrl.core.fileio import atomic_write_text

        with self.lock:
            entry = self.state[job.run]
            for k, v in fields.items():
                if k.endswith("_s") and isinstance(v, float):
                    v = round(entry.get(k, 0.0) + v, 1)  # summed over the sittings
                entry[k] = v
            done = sum(1 for run in self.runs if self.state[run]["state"] in ("done", "skipped"))
            doc = {"plan": self.plan_doc, "jobs": self.state}
            atomic_write_text(self.path, json.dumps(doc, indent=1, default=list) + "\n")
            if self._on_done is not None:
                self._on_done(done, len(self.jobs))
            if message is not None:
                elapsed = time.monotonic() - self.t0
                h, rem = divmod(int(elapsed), 3600)
                self._say(
                    f"[{done}/{len(self.jobs)} done, {h}:{rem // 60:02d}:{rem % 60:02d}] "
                    f"{job.model} seed {job.seed}: {message}"
                )
