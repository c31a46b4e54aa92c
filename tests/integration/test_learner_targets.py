"""The slow target inside the learner loop, as a real `fusion learner` process.

A real replay (over a real router on loopback) holds synthetic transitions; the learner runs a
small budget with a checkpoint after nearly every update (``checkpoint_period_s`` of 1 ms), and
each checkpoint holds the online and the target network of its learner step. From them:

- hard: the target is a copy of the online network taken after every ``target_period_updates``
  updates and held until the next copy;
- soft: each update moves the target by ``tau`` towards the online network of that step
  (theta_bar <- theta_bar + tau (theta - theta_bar), one ``lerp_`` over the packed buffers).
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import torch
from conftest import (
    child_env,
    free_port,
    fusion_argv,
    random_transitions,
    stop_process,
    wait_port,
)

from fusionrl.core.config import ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session
from fusionrl.learner.checkpoint import list_checkpoints, load_checkpoint
from fusionrl.replay.client import InfoTimeout, Inserter, info

pytestmark = pytest.mark.integration

RUN = "itest-targets"
PERIOD = 10  # target_period_updates of the hard schedule
UPDATES = 30  # a multiple of PERIOD: the last checkpoint is taken right after a copy
TAU = 0.25  # large, so one soft step is far above float32 rounding

CONFIG = """
[replay]
capacity = 4096
min_size_to_sample = 256
stats_period_s = 0.5

[learner]
threads = 1
publish_period_updates = 1000
checkpoint_period_s = 0.001
checkpoint_keep = 1000
stats_period_s = 0.5
"""


@pytest.fixture(scope="module")
def filled_replay(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    """A router and a replay holding 512 transitions; yields (endpoint, config file)."""
    tmp = tmp_path_factory.mktemp("targets")
    config = tmp / "config.toml"
    config.write_text(CONFIG)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen(
        fusion_argv("router", "--listen", endpoint), env=child_env(), stderr=subprocess.DEVNULL
    )
    replay = None
    try:
        wait_port(port)
        replay = subprocess.Popen(
            fusion_argv("replay", "--run", RUN, "--connect", endpoint, "--config", str(config)),
            env=child_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.STDOUT,
        )
        with open_session(ZenohConfig(run=RUN, connect=(endpoint,))) as session:
            inserter = Inserter(session, Keys(RUN), actor_id="feeder", put_timeout_s=60.0)
            for seed in range(4):
                inserter.insert(random_transitions(128, seed))
            assert inserter.flush(60.0), "the replay did not take the transitions"
            inserter.close()
            _wait_for_size(session, 512)
        yield endpoint, config
    finally:
        if replay is not None:
            stop_process(replay, 20.0)
        stop_process(router)


def _wait_for_size(session: Any, size: int, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if info(session, Keys(RUN), timeout_s=1.0).get("replay/size", 0) >= size:
                return
        except InfoTimeout:
            pass
        time.sleep(0.2)
    raise AssertionError(f"the replay did not reach {size} transitions in {timeout_s} s")


def _with(config: Path, tmp_path: Path, **learner: Any) -> Path:
    """The module's config with more [learner] values."""
    extra = "".join(f"{k} = {v!r}\n".replace("'", '"') for k, v in learner.items())
    path = tmp_path / "learner.toml"
    path.write_text(
        config.read_text().replace(
            "[learner]\n", f"[learner]\ntarget_period_updates = {PERIOD}\n{extra}"
        )
    )
    return path


def _run_learner(endpoint: str, config: Path, ckpt_dir: Path, *extra: str) -> dict[int, Any]:
    """One learner run to its budget; returns {learner step: checkpoint}."""
    done = subprocess.run(
        fusion_argv(
            "learner",
            "--run",
            RUN,
            "--connect",
            endpoint,
            "--config",
            str(config),
            "--checkpoint-dir",
            str(ckpt_dir),
            "--updates",
            str(UPDATES),
            *extra,
        ),
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    found = {c.learner_step: c for c in map(load_checkpoint, list_checkpoints(ckpt_dir))}
    assert max(found) == UPDATES
    return found


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.timeout(240)
def test_hard_target_is_the_online_network_of_the_last_multiple_of_the_period(
    filled_replay: tuple[str, Path], tmp_path: Path
) -> None:
    endpoint, config = filled_replay
    config = _with(config, tmp_path, target_update="hard")
    ckpts = _run_learner(endpoint, config, tmp_path / "ckpt", "--id", "learner-hard")
    steps = sorted(ckpts)
    assert len(steps) >= UPDATES // 2, f"too few checkpoints to check the schedule: {steps}"
    copies = [s for s in steps if s > 0 and s % PERIOD == 0]
    assert copies, steps
    for s in copies:  # right after a copy the two networks are the same
        assert _same(ckpts[s].target, ckpts[s].online), f"step {s}: target is not the online copy"
    checked_held = 0
    for s in steps:
        if s % PERIOD == 0:
            continue
        # between copies the online network moves on and the target stays
        assert not _same(ckpts[s].target, ckpts[s].online), f"step {s}: target follows online"
        last_copy = s - s % PERIOD
        if last_copy > 0 and last_copy in ckpts:
            assert _same(ckpts[s].target, ckpts[last_copy].online), (s, last_copy)
            checked_held += 1
    assert checked_held >= PERIOD, f"too few held targets checked: {steps}"


@pytest.mark.timeout(240)
def test_soft_target_moves_tau_towards_the_online_network_every_update(
    filled_replay: tuple[str, Path], tmp_path: Path
) -> None:
    endpoint, config = filled_replay
    config = _with(config, tmp_path, target_update="soft", target_tau=TAU)
    ckpts = _run_learner(endpoint, config, tmp_path / "ckpt", "--id", "learner-soft")
    pairs = [(s, s + 1) for s in sorted(ckpts) if s + 1 in ckpts]
    assert len(pairs) >= UPDATES // 2, f"too few consecutive checkpoints: {sorted(ckpts)}"
    for before, after in pairs:
        old, new = ckpts[before].target, ckpts[after]
        for name, value in new.target.items():
            expected = torch.lerp(old[name], new.online[name], TAU)
            torch.testing.assert_close(value, expected, rtol=0, atol=1e-6, msg=f"{after}: {name}")
        assert not _same(new.target, new.online)
