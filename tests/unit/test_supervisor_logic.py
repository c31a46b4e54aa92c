"""The supervisor's pieces alone: backoff, scaling plan, config file, control, stats, children."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from types import SimpleNamespace

import pytest

from fusionrl.app.children import (
    Backoff,
    Child,
    ClusterError,
    child_env,
    plan_scaling,
    settings_to_toml,
    stop_children,
    write_settings,
)
from fusionrl.app.control import ActorControl
from fusionrl.app.supervisor import StatsTracker, prepare_run
from fusionrl.core.config import Settings, load_settings
from fusionrl.core.keys import Keys

SLEEPER = [sys.executable, "-c", "import time; time.sleep(60)"]
# Ignores SIGTERM: only SIGKILL ends it.
STUBBORN = [
    sys.executable,
    "-c",
    "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
    "print('rea' + 'dy-ok', flush=True); time.sleep(60)",
]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie still answers kill(0); it is dead for our purposes.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _wait_dead(pid: int, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not _alive(pid):
            return True
        time.sleep(0.02)
    return False


def _child(tmp_path: Path, argv: list[str], name: str = "c") -> Child:
    log_path = tmp_path / f"{name}.log"
    return Child(name, "actor", argv, log_path, Backoff(1.0, 8.0, 30.0), child_env())


# ---------------------------------------------------------------- backoff and scaling


def test_backoff_doubles_caps_and_resets_after_a_healthy_run() -> None:
    b = Backoff(base_s=1.0, max_s=5.0, healthy_after_s=30.0)
    assert [b.next_delay_s(0.1) for _ in range(5)] == [1.0, 2.0, 4.0, 5.0, 5.0]
    assert b.crashes_in_row == 5
    assert b.next_delay_s(31.0) == 1.0  # it ran long enough: a fresh crash
    assert b.crashes_in_row == 1


@pytest.mark.parametrize(
    ("running", "target", "start", "stop"),
    [
        ([], 2, [0, 1], []),
        ([0, 1], 3, [2], []),
        ([0, 2], 3, [1], []),  # fills the gap left by a retired actor
        ([0, 1, 2], 1, [], [2, 1]),  # the highest indices leave first
        ([0, 1], 2, [], []),
        ([3], 0, [], [3]),
    ],
)
def test_plan_scaling(running: list[int], target: int, start: list[int], stop: list[int]) -> None:
    assert plan_scaling(running, target) == (start, stop)


def test_plan_scaling_rejects_a_negative_target() -> None:
    with pytest.raises(ValueError, match="-1"):
        plan_scaling([0], -1)


# ---------------------------------------------------------------- the config file


def test_settings_round_trip_through_toml(tmp_path: Path) -> None:
    settings = load_settings(
        None,
        {
            "zenoh": {"connect": ("tcp/127.0.0.1:7999",), "run": "r1"},
            "learner": {"total_updates": 123, "checkpoint_dir": '/x/y "q"'},
            "cluster": {"wall_limit_s": 12.5},
        },
        preset="local",
    )
    path = tmp_path / "config.toml"
    write_settings(settings, path)
    assert Settings(**tomllib.loads(path.read_text())) == settings
    # A child reading the file with load_settings sees the same settings.
    assert load_settings(path) == settings
    assert "[learner]" in settings_to_toml(settings)


def test_write_settings_refuses_a_lossy_file(tmp_path: Path) -> None:
    # A None where the default is a value cannot be written (TOML has no null).
    bad = Settings().model_copy(
        update={"cluster": Settings().cluster.model_copy(update={"runs_dir": None})}
    )
    with pytest.raises(ClusterError, match="TOML"):
        write_settings(bad, tmp_path / "config.toml")


def test_prepare_run_lays_out_the_run_folder(tmp_path: Path) -> None:
    run_dir = tmp_path / "runs" / "r"
    resolved, path = prepare_run(Settings(), run_dir=run_dir, endpoint="tcp/127.0.0.1:7001")
    for sub in ("logs", "checkpoints", "snapshots", "tensorboard", "plots"):
        assert (run_dir / sub).is_dir()
    assert path == run_dir / "config.toml"
    child_view = load_settings(path)
    assert child_view.zenoh.connect == ("tcp/127.0.0.1:7001",)
    assert child_view.learner.checkpoint_dir == str(run_dir / "checkpoints")
    assert child_view.replay.snapshot_dir == str(run_dir / "snapshots")
    assert (run_dir / "endpoint").read_text().strip() == "tcp/127.0.0.1:7001"
    assert resolved == child_view


def test_child_env_drops_fusion_variables(monkeypatch: pytest.MonkeyPatch) -> None:
    # config.toml already holds the resolved values; an env var must not override a CLI value.
    monkeypatch.setenv("FUSION_LEARNER__TOTAL_UPDATES", "5")
    env = child_env(threads=1)
    assert not any(k.startswith("FUSION_") for k in env)
    assert env["OMP_NUM_THREADS"] == "1"


# ---------------------------------------------------------------- control/actors


def _query(n: str | None) -> SimpleNamespace:
    replies: list[tuple[str, str]] = []
    q = SimpleNamespace(
        parameters={"n": n} if n is not None else {},
        key_expr="fusion/r/control/actors",
        replies=replies,
    )
    q.reply = lambda key, body: replies.append(("ok", body))
    q.reply_err = lambda body: replies.append(("err", body))
    return q


def test_actor_control_reads_and_sets_the_target() -> None:
    control = ActorControl(2, max_actors=8)
    control.set_running(["actor-0", "actor-1"])
    q = _query(None)
    control.on_query(q)
    body = json.loads(q.replies[0][1])
    assert body == {"target": 2, "running": 2, "alive": 0, "ids": ["actor-0", "actor-1"]}
    q = _query("5")
    control.on_query(q)
    assert json.loads(q.replies[0][1])["target"] == 5
    assert control.describe()["target"] == 5


@pytest.mark.parametrize("raw", ["x", "-1", "9"])
def test_actor_control_rejects_bad_values_with_an_error_reply(raw: str) -> None:
    control = ActorControl(2, max_actors=8)
    q = _query(raw)
    control.on_query(q)
    kind, body = q.replies[0]
    assert kind == "err"
    assert raw in json.loads(body)["error"]
    assert control.describe()["target"] == 2


# ---------------------------------------------------------------- stats tracking


def _sample(key: str, record: object) -> SimpleNamespace:
    payload = json.dumps(record).encode()
    return SimpleNamespace(key_expr=key, payload=SimpleNamespace(to_bytes=lambda: payload))


def test_stats_tracker_sums_env_steps_over_actor_processes(tmp_path: Path) -> None:
    keys = Keys("r")
    tracker = StatsTracker(keys, tmp_path / "stats.jsonl")
    tracker.on_sample(_sample(keys.stats("actor", "actor-0"), {"pid": 1, "actor/env_steps": 100}))
    tracker.on_sample(_sample(keys.stats("actor", "actor-0"), {"pid": 1, "actor/env_steps": 300}))
    # actor-0 restarted: a new pid counting from 0 again
    tracker.on_sample(_sample(keys.stats("actor", "actor-0"), {"pid": 2, "actor/env_steps": 50}))
    tracker.on_sample(_sample(keys.stats("actor", "actor-1"), {"pid": 3, "actor/env_steps": 10}))
    tracker.on_sample(_sample(keys.stats("learner", "learner"), {"learner/learner_steps": 42}))
    tracker.on_sample(_sample(keys.stats("learner", "learner"), ["not", "a", "record"]))
    tracker.on_sample(_sample("fusion/other/stats/actor/a", {"actor/env_steps": 1}))
    assert tracker.env_steps() == 360
    assert tracker.learner_steps() == 42
    tracker.close()
    lines = (tmp_path / "stats.jsonl").read_text().splitlines()
    assert len(lines) == 5
    assert json.loads(lines[-1])["role"] == "learner"


# ---------------------------------------------------------------- children


def test_child_runs_in_its_own_group_and_logs(tmp_path: Path) -> None:
    c = _child(tmp_path, [sys.executable, "-c", "print('hello from the child')"])
    c.start()
    assert c.proc is not None
    c.proc.wait(10)
    assert c.poll() == 0
    c.close_log()
    text = (tmp_path / "c.log").read_text()
    assert "hello from the child" in text
    assert "start #0" in text


def test_stop_children_terms_then_kills_the_stubborn(tmp_path: Path) -> None:
    polite = _child(tmp_path, SLEEPER, "polite")
    stubborn = _child(tmp_path, STUBBORN, "stubborn")
    polite.start()
    stubborn.start()
    assert polite.pid is not None and stubborn.pid is not None
    assert os.getpgid(polite.pid) == polite.pid  # a group leader: killpg reaches its helpers
    deadline = time.monotonic() + 10
    while "ready-ok" not in (tmp_path / "stubborn.log").read_text() and time.monotonic() < deadline:
        time.sleep(0.02)
    t0 = time.monotonic()
    codes = stop_children([polite, stubborn], timeout_s=0.5)
    assert codes["polite"] == -signal.SIGTERM
    assert codes["stubborn"] == -signal.SIGKILL
    assert time.monotonic() - t0 < 5


def test_children_die_with_a_sigkilled_supervisor(tmp_path: Path) -> None:
    """PR_SET_PDEATHSIG: no orphans even when the supervisor gets no chance to clean up."""
    pid_file = tmp_path / "child.pid"
    script = (
        "import sys, time\n"
        "from pathlib import Path\n"
        "from fusionrl.app.children import Backoff, Child, child_env\n"
        f"c = Child('a', 'actor', {SLEEPER!r}, Path({str(tmp_path / 'a.log')!r}),"
        " Backoff(1, 1, 1), child_env())\n"
        "c.start()\n"
        f"Path({str(pid_file)!r}).write_text(str(c.pid))\n"
        "time.sleep(60)\n"
    )
    sup = subprocess.Popen([sys.executable, "-c", script], env=child_env())
    try:
        deadline = time.monotonic() + 15
        while not pid_file.exists() and time.monotonic() < deadline:
            time.sleep(0.02)
        child_pid = int(pid_file.read_text())
        time.sleep(0.3)  # let the launcher exec the child
        assert _alive(child_pid)
        sup.kill()
        sup.wait(5)
        assert _wait_dead(child_pid), f"child {child_pid} outlived its SIGKILLed supervisor"
    finally:
        sup.kill()


# ---------------------------------------------------------------- monitor view and table


def _live(key: str, kind: str) -> SimpleNamespace:
    import zenoh

    sample_kind = zenoh.SampleKind.DELETE if kind == "delete" else zenoh.SampleKind.PUT
    return SimpleNamespace(key_expr=key, kind=sample_kind)


def test_cluster_view_tracks_liveliness_and_stats() -> None:
    from fusionrl.app.monitor import ClusterView

    keys = Keys("r")
    view = ClusterView(keys)
    assert not view.complete()  # nobody yet
    view.on_alive(_live(keys.alive("learner", "learner"), "put"))
    view.on_alive(_live(keys.alive("actor", "actor-0"), "put"))
    view.on_stats(_sample(keys.stats("learner", "learner"), {"learner/learner_steps": 7}))
    assert not view.complete()  # actor-0 has not reported yet
    view.on_stats(_sample(keys.stats("actor", "actor-0"), {"actor/env_steps": 3}))
    assert view.complete()
    view.on_alive(_live(keys.alive("actor", "actor-0"), "delete"))
    snap = view.snapshot()
    assert snap["roles"]["learner"]["learner"]["alive"] is True
    assert snap["roles"]["learner"]["learner"]["stats"]["learner/learner_steps"] == 7
    assert snap["roles"]["actor"]["actor-0"]["alive"] is False  # gone, still listed a while
    json.dumps(snap)  # what --once --json prints


def test_render_fills_the_tables_from_the_real_keys() -> None:
    from rich.console import Console

    from fusionrl.app.monitor import render

    snap = {
        "roles": {
            "replay": {
                "replay": {
                    "alive": True,
                    "age_s": 0.1,
                    "stats": {
                        "replay/size": 1234,
                        "replay/capacity": 100000,
                        "replay/rejects": {"bad": 2, "dup": 1},
                        "replay/resident_bytes": 300 * 2**20,
                    },
                }
            },
            "learner": {
                "learner": {
                    "alive": True,
                    "age_s": 0.1,
                    "stats": {"learner/updates_per_s": 88.5, "learner/avg_max_q": -1.25},
                }
            },
            "actor": {
                "actor-0": {
                    "alive": True,
                    "age_s": 0.1,
                    "stats": {"actor/epsilon": 0.5, "actor/sensor_present": [1.0, 0.5, 0.25]},
                }
            },
            "supervisor": {"local": {"alive": True, "age_s": 0.1, "stats": {}}},
        }
    }
    console = Console(width=200, record=True)
    console.print(render(snap))
    text = console.export_text()
    for expected in (
        "1,234",
        "100,000",
        "300M",
        "88.5",
        "-1.250",
        "0.500",
        "100/50/25",
        "supervisor/local",
    ):
        assert expected in text, expected
    assert " 3 " in text  # rejects summed over reasons


# ---------------------------------------------------------------- the CLI


def test_train_rejects_a_bad_value_before_anything_starts(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from fusionrl.app.cli import app

    res = CliRunner().invoke(app, ["train", "--envs", "0", "--runs-dir", str(tmp_path)])
    assert res.exit_code == 2
    assert "actor.num_envs" in res.output
    assert not list(tmp_path.iterdir())  # no run folder, no process


def test_scale_compose_without_the_compose_module_says_so(monkeypatch: pytest.MonkeyPatch) -> None:
    import builtins

    from typer.testing import CliRunner

    from fusionrl.app.cli import app

    real_import = builtins.__import__

    def no_compose(name: str, *args: object, **kw: object) -> object:
        if name == "fusionrl.app.compose":
            raise ModuleNotFoundError(name=name)
        return real_import(name, *args, **kw)

    monkeypatch.setattr(builtins, "__import__", no_compose)
    res = CliRunner().invoke(app, ["scale", "actors", "3", "--compose"])
    assert res.exit_code == 2
    assert "fusionrl.app.compose" in res.output


def test_scale_and_monitor_find_the_run_through_its_endpoint_file(tmp_path: Path) -> None:
    from fusionrl.app.cluster_cli import _connect_to_run

    settings = load_settings(None, {"zenoh": {"run": "r"}, "cluster": {"runs_dir": str(tmp_path)}})
    assert _connect_to_run(settings, None).connect == ("tcp/127.0.0.1:7447",)
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "endpoint").write_text("tcp/127.0.0.1:40001\n")
    assert _connect_to_run(settings, None).connect == ("tcp/127.0.0.1:40001",)
    explicit = load_settings(None, {"zenoh": {"run": "r", "connect": ("tcp/10.0.0.1:7447",)}})
    assert _connect_to_run(explicit, ["tcp/10.0.0.1:7447"]).connect == ("tcp/10.0.0.1:7447",)


def test_an_earlier_run_folder_is_moved_aside_not_deleted(tmp_path: Path) -> None:
    from fusionrl.app.cluster_cli import _archive

    run_dir = tmp_path / "default"
    assert _archive(run_dir) is None  # nothing there
    run_dir.mkdir()
    (run_dir / "config.toml").write_text("")
    moved = _archive(run_dir)
    assert moved is not None and (moved / "config.toml").exists()
    assert not run_dir.exists()


def test_toml_values_of_every_kind() -> None:
    from fusionrl.app.children import _toml_value

    assert _toml_value(True) == "true"
    assert _toml_value(3) == "3"
    assert _toml_value(float("inf")) == "inf"
    assert _toml_value('a "b"\n') == '"a \\"b\\"\\n"'
    assert tomllib.loads("x = " + _toml_value({"a": 1, "b c": [1.5, "x"], "n": None}))["x"] == {
        "a": 1,
        "b c": [1.5, "x"],
    }
    with pytest.raises(TypeError, match="object"):
        _toml_value(object())


def test_stop_children_hurries_when_asked(tmp_path: Path) -> None:
    stubborn = _child(tmp_path, STUBBORN, "stubborn")
    stubborn.start()
    deadline = time.monotonic() + 10
    while "ready-ok" not in (tmp_path / "stubborn.log").read_text() and time.monotonic() < deadline:
        time.sleep(0.02)
    t0 = time.monotonic()
    codes = stop_children([stubborn], timeout_s=60, hurry=lambda: time.monotonic() - t0 > 0.3)
    assert codes["stubborn"] == -signal.SIGKILL
    assert time.monotonic() - t0 < 5  # not the 60 s


# ---------------------------------------------------------------- summary


def test_finish_run_writes_summary_and_plot_from_the_recorded_stats(tmp_path: Path) -> None:
    from rich.console import Console

    from fusionrl.app.summary import finish_run
    from fusionrl.app.supervisor import RunResult

    stats = tmp_path / "stats.jsonl"
    with stats.open("w") as f:
        for i in range(1, 11):
            rec = {"role": "learner", "time_s": 100.0 + i, "learner/learner_steps": 50 * i}
            rec.update({"learner/loss": 0.1 / i, "learner/avg_max_q": -0.1 * i})
            f.write(json.dumps(rec) + "\n")
            f.write(
                json.dumps({"role": "actor", "time_s": 100.0 + i, "actor/env_steps": 400 * i})
                + "\n"
            )
    result = RunResult(
        reason="budget",
        wall_s=20.0,
        learner_steps=500,
        env_steps=4000,
        restarts={"actor-0": 1},
        exit_codes={},
        policy_path=None,
        stats_path=stats,
        endpoint="tcp/127.0.0.1:1",
    )
    console = Console(record=True, width=200)
    summary = finish_run(Settings(), result, run_dir=tmp_path, console=console, evaluate=False)
    written = json.loads((tmp_path / "summary.json").read_text())
    assert written == summary
    assert written["updates_per_s"] == pytest.approx(500 / 9, abs=0.01)  # first to last: 9 s
    assert written["env_steps_per_s"] == pytest.approx(4000 / 9, abs=0.01)
    assert written["restarts"] == {"actor-0": 1}
    assert written["evaluation"] is None
    assert (tmp_path / "plots" / "training.png").stat().st_size > 1000
