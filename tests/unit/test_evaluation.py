"""Evaluation: deterministic given the configurations, a reproducible random baseline, masks.

The rollout logic is tested against a small fake batched arena (exact arithmetic, no physics)
so these tests say what `evaluate` does, not what the arena does; the tests at the end run
the real vector arena and the shipped configurations.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
import torch

from fusionrl import evaluation as ev
from fusionrl.evaluation import rollout
from fusionrl.models import make_q_network


class FakeVectorArena:
    """K 1-D arenas: the robot at x moves +-0.1 m; the can at c; the grip spot is x + 0.2.

    Reward -|c - (x+0.2)| / 3; a collision never happens; grip (action 6) within 5 cm succeeds
    and terminates; 100 steps truncate; SAME_STEP autoreset back to the episode's start.
    The robot's scan reads the gap to the can on every beam, the corners read 1.0 and 2.0.
    """

    def __init__(self, num_envs: int, config: Any = None, seed: int | None = None) -> None:
        self.n = num_envs
        self.max_steps = 100 if config is None else config.max_episode_steps

    def _obs(self) -> dict[str, np.ndarray]:
        scans = np.zeros((self.n, 3, 128), np.float32)
        scans[:, 0, :] = (self.c - self.x)[:, None]
        scans[:, 1, :] = 1.0
        scans[:, 2, :] = 2.0
        return {"scans": scans, "present": np.ones((self.n, 3), bool)}

    def _dist(self) -> np.ndarray:
        return np.abs(self.c - (self.x + 0.2))

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple:
        self.x0 = np.asarray(options["robot"])[:, 0].astype(np.float64)
        self.c0 = np.asarray(options["can"])[:, 0].astype(np.float64)
        self.x, self.c = self.x0.copy(), self.c0.copy()
        self.t = np.zeros(self.n, int)
        return self._obs(), {"distance": self._dist()}

    def step(self, actions: np.ndarray) -> tuple:
        actions = np.asarray(actions)
        self.x = self.x + np.where(actions == 0, 0.1, np.where(actions == 1, -0.1, 0.0))
        self.t += 1
        dist = self._dist()
        success = (actions == 6) & (dist < 0.05)
        reward = (-dist / 3.0).astype(np.float32)
        terminated = success
        truncated = (self.t >= self.max_steps) & ~terminated
        info = {
            "distance": dist.copy(),
            "success": success.copy(),
            "collision": np.zeros(self.n, bool),
        }
        ended = terminated | truncated
        self.x[ended], self.t[ended] = self.x0[ended], 0
        return self._obs(), reward, terminated, truncated, info

    def close(self) -> None:
        pass


class TinyPolicy(torch.nn.Module):
    """Greedy: forward while the can is further than the grip spot, grip when close."""

    def forward(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        gap = scans[:, 0, 0] - 0.2
        q = torch.zeros(scans.shape[0], 7)
        q[:, 0] = gap  # forward is worth the remaining gap
        q[:, 6] = 0.05 - gap.abs()  # grip wins once the gap is under 5 cm
        return q


@pytest.fixture
def fake_arena(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(
        rollout, "_make_vector_env", lambda n, cfg, seed: FakeVectorArena(n, cfg, seed)
    )


def _configs(n: int = 6) -> np.ndarray:
    rng = np.random.default_rng(3)
    cfg = np.zeros((n, 5))
    cfg[:, 0] = rng.uniform(-1.0, 0.0, n)
    cfg[:, 3] = cfg[:, 0] + 0.2 + 0.1 * rng.integers(0, 8, n)  # reachable by 0.1 m moves
    return cfg


def test_tiny_policy_is_deterministic_and_batch_independent(fake_arena: None) -> None:
    configs = _configs()
    a = ev.evaluate(TinyPolicy(), configs=configs)
    b = ev.evaluate(TinyPolicy(), configs=configs)
    np.testing.assert_array_equal(a.returns, b.returns)
    np.testing.assert_array_equal(a.final_distances, b.final_distances)
    assert a.successes.all()
    assert (a.final_distances < 0.05).all()
    # Each episode's outcome depends on its own configuration only, not on the batch.
    part = ev.evaluate(TinyPolicy(), configs=configs[2:4])
    np.testing.assert_array_equal(part.returns, a.returns[2:4])
    np.testing.assert_array_equal(part.lengths, a.lengths[2:4])


def test_returns_are_the_reward_sums_by_hand(fake_arena: None) -> None:
    # Robot at 0, can at 0.4: one step forward (gap 0.4 -> 0.3 ... ) until grip.
    configs = np.array([[0.0, 0, 0, 0.4, 0]])
    res = ev.evaluate(TinyPolicy(), configs=configs)
    # steps: forward (d 0.1), forward (d 0.0), grip (d 0.0, success)
    np.testing.assert_allclose(res.returns, [-(0.1 + 0.0 + 0.0) / 3.0], atol=1e-6)
    assert res.lengths.tolist() == [3]
    s = res.summary()
    assert s["success_rate"] == 1.0 and s["within_10cm"] == 1.0


def test_random_baseline_reproducible_with_seed(fake_arena: None) -> None:
    configs = _configs(8)
    a = ev.evaluate("random", configs=configs, seed=5)
    b = ev.evaluate("random", configs=configs, seed=5)
    c = ev.evaluate("random", configs=configs, seed=6)
    np.testing.assert_array_equal(a.returns, b.returns)
    assert not np.array_equal(a.returns, c.returns)
    assert a.policy == "random" and a.meta["seed"] == 5


@pytest.mark.parametrize("sensors", list(ev.SENSOR_SETS))
def test_sensor_mask_applied(fake_arena: None, sensors: str) -> None:
    seen: list[tuple[np.ndarray, np.ndarray]] = []

    def record(scans: np.ndarray, present: np.ndarray) -> np.ndarray:
        seen.append((scans.copy(), present.copy()))
        return np.full(len(scans), 6)

    ev.evaluate(record, configs=_configs(3), sensors=sensors)
    keep = np.array(ev.SENSOR_SETS[sensors])
    for scans, present in seen:
        assert (present == keep[None, :]).all()
        assert (scans[:, ~keep, :] == 0).all()
        assert (scans[:, keep, :] != 0).all()  # a kept sensor is left as the arena gave it


def test_bad_inputs_name_the_value(fake_arena: None) -> None:
    with pytest.raises(ev.EvalError, match="sensors='corner1'"):
        ev.evaluate("random", configs=_configs(2), sensors="corner1")
    with pytest.raises(ev.EvalError, match=r"\(N, 5\)"):
        ev.evaluate("random", configs=np.zeros((2, 4)))
    with pytest.raises(ev.EvalError, match="does not exist"):
        ev.evaluate("/nonexistent/w.safetensors", configs=_configs(2))


def test_a_file_that_is_not_weights_is_refused(fake_arena: None, tmp_path: Any) -> None:
    bad = tmp_path / "notes.safetensors"
    bad.write_text("not a safetensors file")
    with pytest.raises(ev.EvalError, match="notes.safetensors"):
        ev.evaluate(bad, configs=_configs(2))


def test_result_round_trips_through_json(fake_arena: None) -> None:
    res = ev.evaluate(TinyPolicy(), configs=_configs(4), sensors="robot")
    back = ev.EvalResult.from_dict(res.to_dict())
    np.testing.assert_array_equal(back.returns, res.returns)
    np.testing.assert_array_equal(back.successes, res.successes)
    assert back.sensors == "robot" and back.summary() == res.summary()


def test_summary_by_hand() -> None:
    s = ev.summarize(
        np.array([-4.0, -3.0, -2.0, -1.0, 0.0]),
        np.array([0, 0, 1, 1, 1]),
        np.array([0.05, 0.10, 0.11, 0.5, 0.0]),
    )
    assert s["median_return"] == -2.0
    assert s["iqr_return"] == pytest.approx(2.0)  # -1 - (-3)
    assert s["success_rate"] == pytest.approx(0.6)
    assert s["within_10cm"] == pytest.approx(0.6)  # 0.05, 0.10 and 0.0


def test_configs_round_trip(tmp_path: Any) -> None:
    cfg = _configs(5)
    ev.save_configs(tmp_path / "c.json", cfg, seed=1)
    np.testing.assert_array_equal(ev.load_configs(tmp_path / "c.json"), cfg)
    with pytest.raises(ev.EvalError, match="does not exist"):
        ev.load_configs(tmp_path / "missing.json")


def test_eval_cli_writes_record_and_skips_existing(fake_arena: None, tmp_path: Any) -> None:
    from typer.testing import CliRunner

    from fusionrl.app.cli import app

    cfg_file = tmp_path / "configs.json"
    ev.save_configs(cfg_file, _configs(5), seed=None)
    out = tmp_path / "evals" / "random__robot.json"
    args = [
        "eval",
        "--weights",
        "random",
        "--sensors",
        "robot",
        "--starts",
        str(cfg_file),
        "--episodes",
        "4",
    ]
    args.append("--no-references")  # the fake arena has no poses for the scripted controller
    res = CliRunner().invoke(app, [*args, "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    record = json.loads(res.stdout)
    assert record["model"] == "random" and record["sensors"] == "robot"
    assert len(record["returns"]) == 4 and record["summary"]["episodes"] == 4.0
    assert json.loads(out.read_text()) == record
    again = CliRunner().invoke(app, [*args, "--out", str(out), "--skip-existing"])
    assert again.exit_code == 0 and "skipped" in again.output
    bad = CliRunner().invoke(app, [*args[:-2], "9"])
    assert bad.exit_code == 2 and "--episodes 9 exceeds the 5" in bad.output


# --------------------------------------------------------------------------- the real arena


def test_shipped_configs_are_valid_placements() -> None:
    from fusionrl.arena import VectorArena

    configs = ev.load_configs()
    assert configs.shape == (100, 5)
    env = VectorArena(len(configs), seed=0)
    # reset raises ValueError naming the row for any colliding or out-of-arena placement
    env.reset(options={"robot": configs[:, :3], "can": configs[:, 3:]})
    env.close()


def test_draw_configs_is_reproducible_and_prefix_stable() -> None:
    a = ev.draw_configs(6, seed=11)
    np.testing.assert_array_equal(a, ev.draw_configs(6, seed=11))
    np.testing.assert_array_equal(a[:3], ev.draw_configs(3, seed=11))
    assert not np.array_equal(a, ev.draw_configs(6, seed=12))


@pytest.fixture
def one_thread() -> Any:
    """Small batches run faster on one torch thread, above all on a shared 2-core machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_real_arena_greedy_network_matches_single_env_rollouts(one_thread: None) -> None:
    """Batched evaluation equals stepping each configuration alone in the single env."""
    from fusionrl.arena import SearchPickEnv

    net = make_q_network("late-acc", seed=0).eval()
    configs = ev.load_configs()[:4]
    batched = ev.evaluate(net, configs=configs, sensors="robot+corner2")
    again = ev.evaluate(net, configs=configs, sensors="robot+corner2")
    np.testing.assert_array_equal(batched.returns, again.returns)
    env = SearchPickEnv(backend="vector")
    for i in (0, 3):
        obs, info = env.reset(options={"robot": configs[i, :3], "can": configs[i, 3:]})
        total, done = 0.0, False
        while not done:
            scans, present = ev.apply_sensor_set(
                obs["scans"][None], obs["present"][None], "robot+corner2"
            )
            with torch.no_grad():
                a = int(net(torch.as_tensor(scans), torch.as_tensor(present)).argmax(1)[0])
            obs, r, term, trunc, info = env.step(a)
            total += float(r)
            done = term or trunc
        assert total == pytest.approx(batched.returns[i], abs=1e-4)
        assert info["distance"] == pytest.approx(batched.final_distances[i], abs=1e-9)
        assert info["success"] == batched.successes[i]


def test_real_arena_random_baseline_reproducible() -> None:
    configs = ev.load_configs()[:10]
    a = ev.evaluate("random", configs=configs, seed=3)
    b = ev.evaluate("random", configs=configs, seed=3)
    np.testing.assert_array_equal(a.returns, b.returns)
    np.testing.assert_array_equal(a.final_distances, b.final_distances)
    assert (a.lengths == 100).sum() >= 8  # random rarely grips the can


def test_eval_cli_each_sensor_set_into_a_folder(fake_arena: None, tmp_path: Any) -> None:
    from typer.testing import CliRunner

    from fusionrl.app.cli import app

    cfg_file = tmp_path / "configs.json"
    ev.save_configs(cfg_file, _configs(3), seed=None)
    out_dir = tmp_path / "evals"
    args = [
        "eval",
        "--weights",
        "random",
        "--sensors",
        "each",
        "--starts",
        str(cfg_file),
        "--no-references",
    ]
    res = CliRunner().invoke(app, [*args, "--out-dir", str(out_dir), "--json"])
    assert res.exit_code == 0, res.output
    records = json.loads(res.stdout)["evaluations"]
    assert [r["sensors"] for r in records] == list(ev.SENSOR_SETS)
    assert sorted(p.name for p in out_dir.iterdir()) == sorted(
        f"random__{s}.json" for s in ev.SENSOR_SETS
    )
    assert (
        records[1]["command"]
        == f"fusion eval --weights random --sensors {list(ev.SENSOR_SETS)[1]} --starts {cfg_file}"
    )
    both = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "x.json")])
    assert both.exit_code == 2 and "--out-dir" in both.output


def test_arena_fault_model_is_off_in_evaluation() -> None:
    from fusionrl.core.config import ArenaConfig

    seen: list[np.ndarray] = []

    def record(scans: np.ndarray, present: np.ndarray) -> np.ndarray:
        seen.append(present.copy())
        return np.full(len(scans), 6)

    faulty = ArenaConfig(sensor_offline_episode_p=1.0, ray_dropout_p=0.5)
    res = ev.evaluate(record, configs=ev.load_configs()[:3], arena=faulty)
    assert all(p.all() for p in seen)  # sensors="all": every sensor present despite p = 1
    assert res.meta["grip_tolerance_m"] == faulty.grip_tolerance_m


# --------------------------------------------------------------------------- references


def test_references_rank_scripted_over_random_and_score_them_0_and_1() -> None:
    configs = ev.draw_configs(40, seed=77)
    refs = ev.references(configs, seed=3)
    scripted, rand = refs["scripted"], refs["random"]
    assert scripted.summary()["success_rate"] >= 0.95  # it knows the true poses
    assert scripted.summary()["within_10cm"] >= 0.95
    assert np.median(scripted.returns) > np.median(refs["stand-still"]) > np.median(rand.returns)
    q_scripted = ev.quality(scripted, refs)
    q_random = ev.quality(rand, refs)
    assert q_scripted["normalised_score"] == pytest.approx(1.0)
    assert q_random["normalised_score"] == pytest.approx(0.0)
    # standing still: the start's reward every step, computed from the start alone
    from fusionrl.arena import world

    d0 = world.can_distances(configs[:, :3], configs[:, 3:])
    np.testing.assert_allclose(refs["stand-still"], world.distance_rewards(d0) * 100)
    assert q_random["stand_still_median_return"] == pytest.approx(np.median(refs["stand-still"]))


def test_quality_refuses_references_of_other_starts() -> None:
    configs = ev.draw_configs(6, seed=5)
    refs = ev.references(configs[:4])
    with pytest.raises(ev.EvalError, match="other starts"):
        ev.quality(ev.evaluate("random", configs=configs), refs)


def test_eval_cli_scripted_prints_the_references(tmp_path: Any) -> None:
    from typer.testing import CliRunner

    from fusionrl.app.cli import app

    cfg_file = tmp_path / "configs.json"
    ev.save_configs(cfg_file, ev.draw_configs(12, seed=8), seed=8)
    res = CliRunner().invoke(
        app, ["eval", "--weights", "scripted", "--starts", str(cfg_file), "--json"]
    )
    assert res.exit_code == 0, res.output
    record = json.loads(res.stdout)
    assert record["model"] == "scripted"
    q = record["quality"]
    assert q["normalised_score"] == pytest.approx(1.0)
    assert q["scripted_success_rate"] == record["summary"]["success_rate"] >= 0.9
    assert q["random_median_return"] < q["stand_still_median_return"]


def _kept_results(root: Any, seeds: tuple[int, ...]) -> Any:
    """A sweep's results folder as fusion sweep leaves it: late-acc's kept weights per seed."""
    from fusionrl.models import weights

    for s in seeds:
        run = root / "runs" / f"late-acc-s{s}"
        run.mkdir(parents=True)
        net = make_q_network("late-acc", seed=s)
        weights.save(
            run / "policy.safetensors", net, architecture="late-acc", version=1, learner_step=10
        )
        (run / "summary.json").write_text(json.dumps({"architecture": "late-acc", "seed": s}))
    return root


def test_eval_cli_of_a_results_folder_marks_each_kept_policy_with_its_seed(
    fake_arena: None, tmp_path: Any
) -> None:
    """`fusion eval --weights RESULTS --starts NEW --out-dir D`: every policy the sweep kept on
    the new starts, records named and marked as a sweep's, the starts beside them, so that
    `fusion compare` pairs two such folders without any hand editing."""
    from typer.testing import CliRunner

    from fusionrl.app.cli import app
    from fusionrl.app.report.load import load_eval_seeds

    cfg_file = tmp_path / "new-starts.json"
    ev.save_configs(cfg_file, _configs(4), seed=7)
    base = _kept_results(tmp_path / "base", (0, 2))
    against = _kept_results(tmp_path / "against", (1, 3, 4))
    args = [
        "eval",
        "--starts",
        str(cfg_file),
        "--sensors",
        "all",
        "--sensors",
        "robot",
        "--no-references",
    ]
    for results in (base, against):
        res = CliRunner().invoke(
            app,
            [*args, "--weights", str(results), "--out-dir", str(tmp_path / f"{results.name}-new")],
        )
        assert res.exit_code == 0, res.output
    evals = tmp_path / "base-new" / "evals"
    assert sorted(p.name for p in evals.iterdir()) == [
        "late-acc__s0__all.json",
        "late-acc__s0__robot.json",
        "late-acc__s2__all.json",
        "late-acc__s2__robot.json",
    ]
    assert (tmp_path / "base-new" / "starts.json").read_bytes() == cfg_file.read_bytes()
    seeds = load_eval_seeds(tmp_path / "against-new" / "evals")
    assert sorted(seeds[("late-acc", "robot")]) == [1, 3, 4]
    record = seeds[("late-acc", "all")][3]
    assert record.meta["run"] == "late-acc-s3" and len(record.returns) == 4
    assert record.meta["command"].startswith(
        f"fusion eval --weights {against / 'runs' / 'late-acc-s3' / 'policy.safetensors'}"
    )
    # each seed's own network: two seeds' untrained policies need not act alike, but the
    # records are the evaluation of that file (the same file evaluated again agrees)
    again = ev.evaluate(
        str(against / "runs" / "late-acc-s3" / "policy.safetensors"),
        configs=_configs(4),
        sensors="all",
    )
    np.testing.assert_array_equal(again.returns, record.returns)

    pair = ["--base", str(tmp_path / "base-new"), "--against", str(tmp_path / "against-new")]
    cmp = CliRunner().invoke(app, ["compare", *pair, "--json"])
    assert cmp.exit_code == 0, cmp.output
    doc = json.loads(cmp.stdout)
    assert doc["base_seeds"] == [0, 2] and doc["against_seeds"] == [1, 3, 4]
    assert doc["starts"] == 4 and doc["stratified"]  # the starts found beside the records
    assert {row["figure"] for row in doc["rows"]} >= {"success_rate", "loop_rate"}

    # misuse fails at once, naming what is wrong
    no_out = CliRunner().invoke(app, [*args, "--weights", str(base)])
    assert no_out.exit_code == 2 and "--out-dir" in no_out.output
    other = tmp_path / "other-starts.json"
    ev.save_configs(other, _configs(3), seed=8)
    clash_args = ["eval", "--starts", str(other), "--no-references", "--weights", str(base)]
    clash = CliRunner().invoke(app, [*clash_args, "--out-dir", str(tmp_path / "base-new")])
    assert clash.exit_code == 2 and "other starts" in clash.output
    empty = tmp_path / "empty"
    (empty / "runs").mkdir(parents=True)
    none = CliRunner().invoke(
        app, [*args, "--weights", str(empty), "--out-dir", str(tmp_path / "e")]
    )
    assert none.exit_code == 2 and "no runs/*/policy.safetensors" in none.output


class Dither(torch.nn.Module):
    """Forward, then backward on odd tenths of the gap (a 2-cycle under greedy), forward second
    best there; grip once the gap is under 5 cm."""

    def forward(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        gap = scans[:, 0, 0] - 0.2
        odd = (torch.round(scans[:, 0, 0] * 10) % 2 == 1).float()
        q = torch.zeros(scans.shape[0], 7)
        q[:, 0] = 0.5  # forward
        q[:, 1] = odd  # backward wins on odd tenths
        q[:, 6] = torch.where(gap.abs() < 0.05, 2.0, -1.0)
        return q


def test_no_undo_rule_breaks_the_greedy_two_cycle(fake_arena: None) -> None:
    cfg = np.zeros((4, 5))
    cfg[:, 3] = 0.2 + 0.1 * np.array([2, 4, 6, 8])  # even tenths: forward first
    greedy = ev.evaluate(Dither(), configs=cfg)
    ruled = ev.evaluate(Dither(), configs=cfg, rule="no-undo")
    assert not greedy.successes.any() and greedy.loops.all()  # F, B, F, B, ... to the limit
    assert ruled.successes.all() and not ruled.loops.any()
    np.testing.assert_array_equal(ruled.lengths, [3, 5, 7, 9])  # k forward moves and the grip
    assert ruled.meta["action_rule"] == "no-undo" and greedy.meta["action_rule"] == "greedy"
    with pytest.raises(ev.EvalError, match="applies to a network"):
        ev.evaluate("random", configs=cfg, rule="no-undo")
    with pytest.raises(ev.EvalError, match="action rule 'sticky'"):
        ev.evaluate(Dither(), configs=cfg, rule="sticky")


def test_eval_cli_rule_names_its_rows_and_compare_pairs_them(
    fake_arena: None, tmp_path: Any
) -> None:
    from typer.testing import CliRunner

    from fusionrl.app.cli import app

    cfg_file = tmp_path / "new-starts.json"
    ev.save_configs(cfg_file, _configs(4), seed=7)
    results = _kept_results(tmp_path / "sweep", (0, 1))
    args = ["eval", "--weights", str(results), "--starts", str(cfg_file), "--no-references"]
    plain = CliRunner().invoke(app, [*args, "--out-dir", str(tmp_path / "plain")])
    ruled = CliRunner().invoke(app, [*args, "--rule", "no-undo", "--out-dir", str(tmp_path / "r")])
    assert plain.exit_code == 0 and ruled.exit_code == 0, plain.output + ruled.output
    record = json.loads((tmp_path / "r" / "evals" / "late-acc+no-undo__s1__all.json").read_text())
    assert record["model"] == "late-acc+no-undo" and record["action_rule"] == "no-undo"
    assert " --rule no-undo" in record["command"] and record["train_seed"] == 1
    pair = ["--base", str(tmp_path / "plain"), "--against", str(tmp_path / "r")]
    missing = CliRunner().invoke(app, ["compare", *pair])
    assert missing.exit_code == 2 and "late-acc+no-undo (all)" in missing.output
    cmp = CliRunner().invoke(
        app, ["compare", *pair, "--against-architecture", "late-acc+no-undo", "--json"]
    )
    assert cmp.exit_code == 0, cmp.output
    assert json.loads(cmp.stdout)["against_seeds"] == [0, 1]
    bad = CliRunner().invoke(app, ["eval", "--weights", "random", "--rule", "no-undo"])
    assert bad.exit_code == 2 and "applies to a network" in bad.output
