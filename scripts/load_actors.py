"""The load figure of docs/reliability.md: many actors on one router, the replay at 1M.

Starts `fusion train` (preset local: its budget is sized for 2 actors, actor.budget_actors) with
``--start`` actors of ``--envs`` arenas each and a 1M-transition replay, waits until the learner
updates, times `fusion scale actors --actors` (the paper's 40 by default), then samples the
run's stats for ``--measure-s`` seconds: ingest (replay inserts/s), learner updates/s, queue
depths (the replay's ingest queue, the actors' send queues and unacknowledged messages), and the
memory of the router, replay, learner and actor processes (RSS, and PSS, which splits the pages
that processes share, such as torch's libraries, among them). Prints one JSON object.

    .venv/bin/python scripts/load_actors.py --start 16 --actors 40 --measure-s 60

It stops the run (SIGTERM) before it exits, whatever happens.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fusionrl.core.command import fusion_argv  # noqa: E402
from fusionrl.core.config import ZenohConfig  # noqa: E402
from fusionrl.core.keys import Keys  # noqa: E402
from fusionrl.core.lifecycle import stop_process  # noqa: E402
from fusionrl.core.session import open_session  # noqa: E402

CONFIG = """
[replay]
capacity = 1000000
min_size_to_sample = 2000
snapshot_period_s = 600.0

[learner]
total_updates = 10000000
checkpoint_period_s = 600.0

[actor]
num_envs = {envs}

[cluster]
actors = {start}
max_actors = 64
router_port = 0
evaluate = false
evaluator = false
wall_limit_s = {wall_s}
"""


def memory_kb(pid: int) -> tuple[int, int] | None:
    """(RSS, PSS) of a process in kB, None when it is gone."""
    try:
        rss = next(
            int(line.split()[1])
            for line in Path(f"/proc/{pid}/status").read_text().splitlines()
            if line.startswith("VmRSS:")
        )
        pss = next(
            int(line.split()[1])
            for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()
            if line.startswith("Pss:")
        )
    except (OSError, StopIteration):
        return None
    return rss, pss


def children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        with contextlib.suppress(OSError):
            out += [int(c) for c in (task / "children").read_text().split()]
    return out


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


class Stats:
    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        self.lock = threading.Lock()
        self.latest: dict[tuple[str, str], dict[str, Any]] = {}

    def on_sample(self, sample: Any) -> None:
        try:
            role, ident = self.keys.parse_role_id(str(sample.key_expr))
            record = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with self.lock:
            self.latest[(role, ident)] = {**record, "_t": time.monotonic()}

    def role(self, role: str, fresh_s: float = 5.0) -> list[dict[str, Any]]:
        now = time.monotonic()
        with self.lock:
            return [
                r for (ro, _), r in self.latest.items() if ro == role and now - r["_t"] < fresh_s
            ]


def _num(records: list[dict[str, Any]], key: str) -> list[float]:
    return [float(r[key]) for r in records if isinstance(r.get(key), int | float)]


def sample(stats: Stats, train_pid: int) -> dict[str, Any]:
    learner = stats.role("learner")
    replay = stats.role("replay")
    actors = stats.role("actor")
    mem: dict[str, list[tuple[int, int]]] = {"router": [], "replay": [], "learner": [], "actor": []}
    for pid in children(train_pid):
        line = cmdline(pid)
        role = next((r for r in ("router", "replay", "learner", "actor") if f" {r} " in line), None)
        m = memory_kb(pid)
        if role is not None and m is not None:
            mem[role].append(m)
            for sub in children(pid):  # a role's own helpers count with it
                if (ms := memory_kb(sub)) is not None:
                    mem[role][-1] = (mem[role][-1][0] + ms[0], mem[role][-1][1] + ms[1])
    sup = memory_kb(train_pid)
    return {
        "t": time.monotonic(),
        "load_1m": os.getloadavg()[0],
        "learner_steps": max(_num(learner, "learner/learner_steps"), default=None),
        "updates_per_s": max(_num(learner, "learner/updates_per_s"), default=None),
        "inserts_per_s": max(_num(replay, "replay/inserts_per_s"), default=None),
        "replay_size": max(_num(replay, "replay/size"), default=None),
        "ingest_queue": max(_num(replay, "replay/ingest_queue_messages"), default=None),
        "actors_reporting": len(actors),
        "env_steps_per_s": sum(_num(actors, "actor/env_steps_per_s")),
        "actor_send_queue_max": max(_num(actors, "actor/insert_queue_messages"), default=None),
        "actor_unacked_max": max(_num(actors, "actor/insert_unacked_messages"), default=None),
        "budget_share": min(_num(actors, "actor/budget_share"), default=None),
        "mem_kb": {
            role: {
                "processes": len(v),
                "rss_each_max": max((r for r, _ in v), default=0),
                "rss_total": sum(r for r, _ in v),
                "pss_total": sum(p for _, p in v),
            }
            for role, v in mem.items()
        }
        | {
            "supervisor": {
                "processes": 1,
                "rss_total": sup[0] if sup else 0,
                "pss_total": sup[1] if sup else 0,
            }
        },
    }


def summarize_samples(samples: list[dict[str, Any]]) -> dict[str, Any]:
    def series(key: str) -> list[float]:
        return [s[key] for s in samples if s.get(key) is not None]

    out: dict[str, Any] = {"samples": len(samples)}
    for key in ("updates_per_s", "inserts_per_s", "env_steps_per_s", "load_1m"):
        v = series(key)
        out[key] = (
            {
                "median": round(statistics.median(v), 1),
                "min": round(min(v), 1),
                "max": round(max(v), 1),
            }
            if v
            else None
        )
    for key in ("ingest_queue", "actor_send_queue_max", "actor_unacked_max", "replay_size"):
        v = series(key)
        out[key + "_peak"] = max(v) if v else None
    steps = [(s["t"], s["learner_steps"]) for s in samples if s["learner_steps"] is not None]
    if len(steps) >= 2:
        out["updates_per_s_overall"] = round(
            (steps[-1][1] - steps[0][1]) / (steps[-1][0] - steps[0][0]), 1
        )
    last = samples[-1]["mem_kb"]
    out["memory_mb_at_end"] = {
        role: {k: round(v / 1024, 1) if k != "processes" else v for k, v in m.items()}
        for role, m in last.items()
    }
    out["actors_reporting_at_end"] = samples[-1]["actors_reporting"]
    out["budget_share_at_end"] = samples[-1]["budget_share"]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--start", type=int, default=16, help="Actors at the start.")
    ap.add_argument("--actors", type=int, default=40, help="Actors after `fusion scale`.")
    ap.add_argument("--envs", type=int, default=1, help="Arenas per actor (K).")
    ap.add_argument("--measure-s", type=float, default=60.0, help="Seconds of sampling.")
    ap.add_argument("--period-s", type=float, default=5.0, help="Seconds between samples.")
    args = ap.parse_args()
    runs = Path(tempfile.mkdtemp(prefix="fusion-load-"))
    config = runs / "load.toml"
    wall_s = 120.0 + args.measure_s + 60.0
    config.write_text(CONFIG.format(envs=args.envs, start=args.start, wall_s=wall_s))
    run = f"load{os.getpid()}"
    fusion = fusion_argv()
    env = {k: v for k, v in os.environ.items() if not k.startswith("FUSION_")}
    env["PYTHONPATH"] = str(REPO)
    t0 = time.monotonic()
    log = open(runs / "train.out", "wb")  # noqa: SIM115 - closed below
    train = subprocess.Popen(
        [*fusion, "train", "--run", run, "--config", str(config), "--runs-dir", str(runs)],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        cwd=REPO,
    )
    result: dict[str, Any] = {
        "command": " ".join(sys.argv),
        "start_actors": args.start,
        "actors": args.actors,
        "envs": args.envs,
        "replay_capacity": 1_000_000,
        "cores": os.cpu_count(),
    }
    try:
        endpoint_file = runs / run / "endpoint"
        while not endpoint_file.exists() and time.monotonic() - t0 < 60:
            time.sleep(0.2)
        endpoint = endpoint_file.read_text().strip()
        keys = Keys(run)
        stats = Stats(keys)
        with open_session(ZenohConfig(run=run, connect=(endpoint,))) as session:
            sub = session.declare_subscriber(keys.stats_all, stats.on_sample)
            while time.monotonic() - t0 < 180:
                steps = _num(stats.role("learner"), "learner/learner_steps")
                if steps and max(steps) > 0:
                    break
                time.sleep(0.5)
            result["learner_first_update_s"] = round(time.monotonic() - t0, 1)
            result["before_scale"] = sample(stats, train.pid)
            t_scale = time.monotonic()
            scale = subprocess.run(
                [
                    *fusion,
                    "scale",
                    "actors",
                    str(args.actors),
                    "--run",
                    run,
                    "--connect",
                    endpoint,
                    "--json",
                    "--timeout-s",
                    "120",
                ],
                env=env,
                capture_output=True,
                text=True,
                timeout=150,
                cwd=REPO,
            )
            result["scale"] = {
                "wall_s": round(time.monotonic() - t_scale, 1),
                "exit": scale.returncode,
                "reply": scale.stdout.strip()[-300:] or scale.stderr.strip()[-300:],
            }
            samples = []
            t_end = time.monotonic() + args.measure_s
            while time.monotonic() < t_end and train.poll() is None:
                time.sleep(args.period_s)
                samples.append(sample(stats, train.pid))
            sub.undeclare()
        result["during"] = summarize_samples(samples)
    finally:
        stop_process(train, 90.0)
        log.close()
        result["total_wall_s"] = round(time.monotonic() - t0, 1)
        result["train_log"] = str(runs / "train.out")
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
