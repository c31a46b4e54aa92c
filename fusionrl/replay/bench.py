"""`fusion bench replay`: the issue's figures, measured on real processes over a router.

Phases: (1) P publisher processes fill a replay of ``transitions`` capacity through a `fusion
router`; ingest is the slope of the replay's own ``inserted_transitions`` counter between 10 %
and 90 % of the fill. (2) Resident memory of the replay process with the table full.
(3) A learner-side :class:`fusionrl.replay.client.BatchFetcher` draws batches of 32 for
``sample_s``. (4) SIGTERM: the replay writes its final snapshot (its own timing); (5) a new replay
process restores it (its own timing). (6) The log's write cost: fresh replays of
``log_cost_transitions`` filled by the same publishers with the log off and on, alternately,
``log_cost_rounds`` times each (the ingest slope of each), and in-process the seconds one
``IngestLog.append`` of a message takes with the default fsync period. Progress goes to stderr; the
caller prints the result.

The replay is started as ``python -c 'serve(...)'`` rather than ``fusion replay``: the CLI
root imports every role's package, and some of those import torch at import time (about
200 MB resident), which is not the replay's memory. ``fusion_cli_baseline_bytes`` reports that
cost separately.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from fusionrl.core.command import fusion_argv
from fusionrl.core.config import ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.net import free_port, wait_port
from fusionrl.core.session import open_session

RUN = "bench-replay"
BATCH = 256  # transitions per experience message (ActorConfig.publish_batch)

PUBLISHER = """
import sys, numpy as np
from fusionrl.core.config import ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session
from fusionrl.core.wire import Transitions
from fusionrl.replay.client import Inserter
endpoint, actor, messages, index = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
K, L, B = 16, 100, 256  # arenas per actor, episode steps (paper Sec. V), batch
rng = np.random.default_rng(index)
pool = rng.integers(0, 5601, (4099, 3, 128)).astype(np.uint16)
t = Transitions.empty(B)
t.present[:] = True
t.next_present[:] = True
env = np.arange(B) % K
with open_session(ZenohConfig(run="__RUN__", connect=(endpoint,))) as s:
    ins = Inserter(s, Keys("__RUN__"), actor_id=actor, queue_size=64, put_timeout_s=60.0)
    for m in range(messages):
        k = m * (B // K) + np.arange(B) // K  # per-arena step counter
        t.episode_id[:] = index * 10**9 + env * 10**6 + k // L
        t.episode_step[:] = k % L
        t.truncated[:] = t.episode_step == L - 1
        obs = (env * 7919 + k) % 4099
        t.scans_mm[:] = pool[obs]
        t.next_scans_mm[:] = pool[(obs + 1) % 4099]
        t.action[:] = k % 7
        ins.insert(t)
    ins.flush(120.0)
    ins.close()
""".replace("__RUN__", RUN)

SERVE = """
import sys, json
from fusionrl.core.config import load_settings
from fusionrl.replay.service import serve
serve(load_settings(overrides=json.loads(sys.argv[1])))
"""


def _log(msg: str) -> None:
    print(f"[bench replay] {msg}", file=sys.stderr, flush=True)


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FUSION_")}
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _start_replay(
    endpoint: str, capacity: int, snap: Path, log: Path, *, ingest_log: bool = True
) -> subprocess.Popen[bytes]:
    overrides = {
        "zenoh": {"run": RUN, "connect": [endpoint]},
        "replay": {
            "capacity": capacity,
            "min_size_to_sample": 1000,
            "snapshot_dir": str(snap),
            "snapshot_period_s": 1e9,  # only the final one, timed
            "stats_period_s": 1.0,
            "log": ingest_log,
        },
    }
    return subprocess.Popen(
        [sys.executable, "-c", SERVE, json.dumps(overrides)],
        env=_env(),
        stdout=open(log, "ab"),  # noqa: SIM115 - the child owns it
        stderr=subprocess.STDOUT,
    )


def _info(session: Any, timeout_s: float = 60.0) -> dict[str, Any]:
    from fusionrl.replay.client import InfoTimeout, info

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return info(session, Keys(RUN), timeout_s=2.0)
        except InfoTimeout:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def _fusion_cli_baseline_bytes() -> int:
    code = (
        "import fusionrl.app.cli; "
        "from fusionrl.core.stats import resident_memory_bytes as r; print(r())"
    )
    out = subprocess.run([sys.executable, "-c", code], env=_env(), capture_output=True, timeout=120)
    try:
        return int(out.stdout.decode().strip().splitlines()[-1])
    except (ValueError, IndexError):
        return -1


def run_bench(
    *,
    publishers: int = 2,
    transitions: int = 1_000_000,
    sample_s: float = 5.0,
    batches_per_fetch: int = 16,
    log_cost_transitions: int = 200_000,
    log_cost_rounds: int = 2,
) -> dict[str, Any]:
    from fusionrl.replay.client import BatchFetcher

    work = Path(tempfile.mkdtemp(prefix="fusion-bench-replay-"))
    snap, log = work / "snapshots", work / "replay.log"
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    procs: list[subprocess.Popen[bytes]] = []
    result: dict[str, Any] = {"publishers": publishers, "message_transitions": BATCH}
    try:
        router = subprocess.Popen(
            fusion_argv("router", "--listen", endpoint),
            env=_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        procs.append(router)
        wait_port(port, 120.0, every_s=0.1)
        replay = _start_replay(endpoint, transitions, snap, log)
        procs.append(replay)
        with open_session(ZenohConfig(run=RUN, connect=(endpoint,))) as session:
            empty = _info(session)
            _log(f"replay up; resident {empty['replay/resident_bytes'] / 1e6:.0f} MB empty")
            # (1) ingest: fill the table from P publisher processes
            result["ingest_transitions_per_s"] = _fill(
                session, endpoint, publishers, transitions, procs, prefix="bench"
            )
            result["ingest_messages_per_s"] = result["ingest_transitions_per_s"] / BATCH
            time.sleep(1.5)  # one stats period: the replay trims freed payload memory
            full = _info(session)
            lost = full["replay/lost_batches"]
            result["lost_batches"] = sum(lost.values())
            result["rejects"] = full["replay/rejects"]
            _log(f"ingest {result['ingest_transitions_per_s']:.0f} transitions/s")
            # (2) memory with the table full
            size = full["replay/size"]
            result["stored_transitions"] = size
            result["resident_bytes"] = full["replay/resident_bytes"]
            result["resident_bytes_per_transition"] = full["replay/resident_bytes"] / max(size, 1)
            result["table_bytes_per_transition"] = full["replay/table_bytes"] / max(size, 1)
            result["empty_process_resident_bytes"] = empty["replay/resident_bytes"]
            # (3) sampling into the learner's client
            with BatchFetcher(
                session,
                Keys(RUN),
                batches_per_fetch=batches_per_fetch,
                prefetch=4,
                timeout_s=10.0,
            ) as sampler:
                for _ in range(batches_per_fetch * 4):
                    sampler.sample()
                n, t0 = 0, time.perf_counter()
                while time.perf_counter() - t0 < sample_s:
                    sampler.sample()
                    n += 1
                result["sample_batches_per_s"] = n / (time.perf_counter() - t0)
            result["sample_batch_size"] = sampler.batch_size
            result["sample_batches_per_fetch"] = batches_per_fetch
            _log(f"sampling {result['sample_batches_per_s']:.0f} batches/s")
            # (3b) both at once, as in training: one publisher streams while the learner samples
            result.update(_mixed(session, endpoint, sample_s, batches_per_fetch))
            _log(
                f"mixed: {result['mixed_sample_batches_per_s']:.0f} batches/s while ingesting "
                f"{result['mixed_ingest_transitions_per_s']:.0f} transitions/s"
            )
            # (4) snapshot on SIGTERM, (5) restore in a new process
            t0 = time.perf_counter()
            replay.send_signal(signal.SIGTERM)
            replay.wait(300)
            result["shutdown_with_snapshot_s"] = time.perf_counter() - t0
            m = re.findall(r"snapshot of (\d+) transitions to \S+ in ([0-9.]+) s", log.read_text())
            result["snapshot_write_s"] = float(m[-1][1]) if m else None
            result["snapshot_bytes"] = sum(f.stat().st_size for f in snap.rglob("*") if f.is_file())
            replay = _start_replay(endpoint, transitions, snap, log)
            procs.append(replay)
            again = _info(session, timeout_s=300)
            result["restore_s"] = again["replay/restore_s"]
            result["restored_transitions"] = again["replay/size"]
            _log(f"snapshot {result['snapshot_write_s']} s, restore {result['restore_s']} s")
            replay.terminate()
            replay.wait(300)
            # (6) what the log costs
            if log_cost_transitions > 0:
                result.update(
                    _log_cost(
                        session,
                        endpoint,
                        work,
                        publishers,
                        log_cost_transitions,
                        rounds=log_cost_rounds,
                        procs=procs,
                    )
                )
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(60)
                except subprocess.TimeoutExpired:
                    p.kill()
        shutil.rmtree(work, ignore_errors=True)
    result["fusion_cli_baseline_bytes"] = _fusion_cli_baseline_bytes()
    result["floors"] = {
        "ingest_transitions_per_s": 100_000,
        "sample_batches_per_s": 2_000,
        "resident_bytes_per_transition": 1_000,
    }
    result["floors_met"] = {
        "ingest": result.get("ingest_transitions_per_s", 0) >= 100_000,
        "sampling": result.get("sample_batches_per_s", 0) >= 2_000,
        "memory": result.get("resident_bytes_per_transition", 1e9) <= 1_000,
    }
    return result


def _fill(
    session: Any,
    endpoint: str,
    publishers: int,
    transitions: int,
    procs: list[subprocess.Popen[bytes]],
    *,
    prefix: str,
) -> float:
    """Fill the replay from P publisher processes; the ingest slope, transitions/s."""
    per = -(-transitions // (publishers * BATCH))
    start = _info(session)["replay/inserted_transitions"]
    pubs = [
        subprocess.Popen(
            [sys.executable, "-c", PUBLISHER, endpoint, f"{prefix}-{i}", str(per), str(i)],
            env=_env(),
        )
        for i in range(publishers)
    ]
    procs += pubs
    total = per * publishers * BATCH
    points: list[tuple[float, int]] = []
    deadline = time.monotonic() + max(120.0, transitions / 5_000)
    while time.monotonic() < deadline:
        rec = _info(session)
        points.append((time.monotonic(), rec["replay/inserted_transitions"] - start))
        if points[-1][1] >= total:
            break
        time.sleep(0.25)
    for p in pubs:
        p.wait(60)
    return _slope(points, total)


def _log_cost(
    session: Any,
    endpoint: str,
    work: Path,
    publishers: int,
    transitions: int,
    *,
    rounds: int,
    procs: list[subprocess.Popen[bytes]],
) -> dict[str, Any]:
    """Ingest with the log off and on (fresh replays, alternately), and one append in-process."""
    slopes: dict[bool, list[float]] = {False: [], True: []}
    for r in range(rounds):
        for on in (False, True):
            snap = work / f"log-cost-{r}-{int(on)}"
            replay = _start_replay(
                endpoint, transitions, snap, work / "log-cost.log", ingest_log=on
            )
            procs.append(replay)
            _wait_fresh(session)
            slope = _fill(session, endpoint, publishers, transitions, procs, prefix=f"lc{r}{on:d}")
            slopes[on].append(slope)
            _log(f"log {'on' if on else 'off'}: ingest {slope:.0f} transitions/s")
            replay.kill()  # no final snapshot: not what is measured
            replay.wait(60)
            shutil.rmtree(snap, ignore_errors=True)
    off, on_ = (sum(v) / len(v) for v in (slopes[False], slopes[True]))
    return {
        "log_cost_transitions": transitions,
        "ingest_log_off_transitions_per_s": [round(v) for v in slopes[False]],
        "ingest_log_on_transitions_per_s": [round(v) for v in slopes[True]],
        "ingest_log_on_over_off": on_ / off if off else None,
        "log_append_s_per_message": _append_seconds(work / "append-cost"),
    }


def _wait_fresh(session: Any, timeout_s: float = 120.0) -> None:
    """Until the replay answering is a fresh one (size 0): the previous one was killed."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if _info(session)["replay/size"] == 0:
            return
        time.sleep(0.2)
    raise TimeoutError("no fresh replay answered")


def _append_seconds(folder: Path, messages: int = 400) -> float:
    """Seconds per ``IngestLog.append`` of one 256-transition message (~400 KB), fsync every 1 s
    (the default), the fsyncs included."""
    from fusionrl.core.wire import KIND_EXPERIENCE, Transitions, encode
    from fusionrl.replay.log import IngestLog

    payload = encode(Transitions.empty(BATCH), kind=KIND_EXPERIENCE, sender="bench", seq=0)
    log = IngestLog(folder, fsync_period_s=1.0)
    log.start_segment(0)
    t0 = time.perf_counter()
    for _ in range(messages):
        log.append(payload)
        log.sync_if_due()
    log.sync()
    seconds = (time.perf_counter() - t0) / messages
    log.close()
    shutil.rmtree(folder, ignore_errors=True)
    return seconds


def _mixed(
    session: Any, endpoint: str, sample_s: float, batches_per_fetch: int
) -> dict[str, float]:
    from fusionrl.replay.client import BatchFetcher

    messages = int(200_000 * sample_s / BATCH)  # more than one publisher sends in sample_s
    pub = subprocess.Popen(
        [sys.executable, "-c", PUBLISHER, endpoint, "bench-mixed", str(messages), "7"], env=_env()
    )
    try:
        start = _info(session)["replay/inserted_transitions"]
        while _info(session)["replay/inserted_transitions"] == start:  # the publisher is up
            time.sleep(0.1)
        with BatchFetcher(
            session,
            Keys(RUN),
            batches_per_fetch=batches_per_fetch,
            prefetch=4,
            timeout_s=10.0,
        ) as sampler:
            before = _info(session)["replay/inserted_transitions"]
            n, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < sample_s:
                sampler.sample()
                n += 1
            dt = time.perf_counter() - t0
            after = _info(session)["replay/inserted_transitions"]
    finally:
        pub.kill()
        pub.wait(30)
    return {
        "mixed_sample_batches_per_s": n / dt,
        "mixed_ingest_transitions_per_s": (after - before) / dt,
    }


def _slope(points: list[tuple[float, int]], total: int) -> float:
    """Transitions/s between 10 % and 90 % of the fill (start-up and drain excluded)."""
    inner = [(t, n) for t, n in points if 0.1 * total <= n <= 0.9 * total]
    if len(inner) < 2:
        inner = points
    if len(inner) < 2 or inner[-1][0] == inner[0][0]:
        return 0.0
    return (inner[-1][1] - inner[0][1]) / (inner[-1][0] - inner[0][0])
