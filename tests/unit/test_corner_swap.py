"""`fusion eval --corners swapped`: each episode acts on its own robot scan and on the corner
scans another episode of the batch observes at the same step (one fixed derangement), held once
that episode has ended; presence, arena, reward and success stay its own.

The swap itself is tested on arrays, its wiring into `evaluate` against a fake arena that stamps
every scan with its row and step, and its effect on the real vector arena with policies that
read only the corners (outcomes change) or never read them (nothing changes).
"""

from __future__ import annotations

import json
import shlex
from typing import Any

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from fusionrl import evaluation as ev
from fusionrl.app.cli import app
from fusionrl.evaluation import rollout
from fusionrl.models import make_q_network
from fusionrl.models import weights as model_weights

# --------------------------------------------------------------------------- the swap on arrays


def _stamped(n: int, step: int) -> np.ndarray:
    """(n, 3, 128): sensor s of row i at ``step`` reads 1000 * s + 10 * i + step."""
    scans = np.zeros((n, 3, 128), np.float32)
    for s in range(3):
        scans[:, s, :] = (1000 * s + 10 * np.arange(n) + step)[:, None]
    return scans


def test_the_swap_gives_the_partners_corners_and_holds_them_after_it_ended() -> None:
    pairing = np.array([2, 0, 1])
    swap = ev.CornerSwap(pairing)
    present = np.array([[True, True, True], [True, False, True], [True, True, False]])
    live = np.ones(3, bool)
    seen, seen_present = swap.step(_stamped(3, 0), present, live)
    own = _stamped(3, 0)
    np.testing.assert_array_equal(seen[:, 0], own[:, 0])  # the robot's scan: the row's own
    np.testing.assert_array_equal(seen[:, 1:], own[pairing, 1:])  # the corners: the partner's
    np.testing.assert_array_equal(seen_present, present)  # the presence flags: the row's own
    # row 0 ends after step 0: from step 1 on, row 1 (its partner's borrower) keeps row 0's last
    live = np.array([False, True, True])
    for step in (1, 2, 3):
        seen, _ = swap.step(_stamped(3, step), present, live)
        now = _stamped(3, step)
        np.testing.assert_array_equal(seen[:, 0], now[:, 0])
        np.testing.assert_array_equal(seen[1, 1:], own[0, 1:])  # held from step 0
        np.testing.assert_array_equal(seen[0, 1:], now[2, 1:])  # row 2 still live: fresh
        np.testing.assert_array_equal(seen[2, 1:], now[1, 1:])


def test_a_pairing_that_is_no_derangement_is_refused() -> None:
    with pytest.raises(ev.EvalError, match="no fixed point"):
        ev.CornerSwap(np.array([0, 2, 1]))  # 0 sees itself
    with pytest.raises(ev.EvalError, match="permutation"):
        ev.CornerSwap(np.array([1, 0, 0]))


@pytest.mark.parametrize("n", [2, 3, 7, 100, 200])
def test_the_pairing_is_a_seeded_derangement(n: int) -> None:
    for seed in (0, 1, 4242):
        p = ev.corner_pairing(n, seed)
        assert sorted(p.tolist()) == list(range(n))  # a permutation
        assert not np.any(p == np.arange(n))  # no episode sees its own corners
        np.testing.assert_array_equal(p, ev.corner_pairing(n, seed))  # same seed, same pairing
    if n >= 7:
        assert not np.array_equal(ev.corner_pairing(n, 0), ev.corner_pairing(n, 1))
    if n == 2:
        assert ev.corner_pairing(2, 0).tolist() == [1, 0]  # the only derangement of two


def test_fewer_than_two_episodes_cannot_swap() -> None:
    with pytest.raises(ev.EvalError, match="at least 2 episodes"):
        ev.corner_pairing(1, 0)
    with pytest.raises(ev.EvalError, match="at least 2 episodes"):
        ev.evaluate(lambda s, p: np.zeros(len(s)), configs=ev.draw_configs(1, 0), corners="swapped")


# --------------------------------------------------------------------------- wired into evaluate


class StampArena:
    """N fake arenas whose episode i ends after ``configs[i, 0]`` steps whatever the action; its
    scans are stamped as :func:`_stamped` (step: the episode's own), those of the next episode
    after an autoreset read -1 on every sensor, so that a stale read shows."""

    def __init__(self, num_envs: int, config: Any = None, seed: int | None = None) -> None:
        self.n = num_envs

    def _obs(self) -> dict[str, np.ndarray]:
        scans = _stamped(self.n, 0)
        scans += self.t[:, None, None].astype(np.float32)
        scans[self.over] = -1.0
        return {"scans": scans, "present": np.ones((self.n, 3), bool)}

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple:
        self.ends = np.asarray(options["robot"])[:, 0].astype(np.int64)
        self.t = np.zeros(self.n, np.int64)
        self.over = np.zeros(self.n, bool)
        return self._obs(), {}

    def step(self, actions: np.ndarray) -> tuple:
        self.t += 1
        ended = (self.t >= self.ends) & ~self.over
        info = {
            "distance": np.zeros(self.n),
            "success": ended.copy(),
            "collision": np.zeros(self.n, bool),
        }
        self.over |= ended
        return self._obs(), np.zeros(self.n, np.float32), ended, np.zeros(self.n, bool), info

    def close(self) -> None:
        pass


def test_evaluate_feeds_each_episode_its_partners_corners_held_after_the_partner_ended(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(rollout, "_make_vector_env", lambda n, cfg, seed: StampArena(n))
    configs = np.zeros((4, 5))
    configs[:, 0] = [2, 5, 3, 6]  # the episodes' lengths
    inputs: list[tuple[np.ndarray, np.ndarray]] = []

    def record(scans: np.ndarray, present: np.ndarray) -> np.ndarray:
        inputs.append((scans.copy(), present.copy()))
        return np.zeros(len(scans), np.int64)

    res = ev.evaluate(record, configs=configs, corners="swapped", seed=9)
    pairing = np.asarray(res.meta["corner_partners"])
    np.testing.assert_array_equal(pairing, ev.corner_pairing(4, 9))
    assert res.meta["corners"] == "swapped" and "seed 9" in res.meta["corner_pairing"]
    assert res.lengths.tolist() == [2, 5, 3, 6]  # the arena's own episodes
    ends = configs[:, 0].astype(int)
    for t, (scans, present) in enumerate(inputs):
        assert present.all()
        for i in range(4):
            if t >= ends[i]:
                continue  # episode i is over; what its row sees counts for nothing
            assert (scans[i, 0] == 10 * i + t).all()  # its own robot scan, this step
            j = pairing[i]
            last = min(t, ends[j] - 1)  # the partner's last observed step once it ended
            assert (scans[i, 1] == 1000 + 10 * j + last).all()
            assert (scans[i, 2] == 2000 + 10 * j + last).all()
    # the default leaves the observations and the record as they always were
    inputs.clear()
    own = ev.evaluate(record, configs=configs)
    assert "corners" not in own.meta and "corner_partners" not in own.meta
    for t, (scans, _) in enumerate(inputs):
        live = t < ends
        np.testing.assert_array_equal(scans[live], _stamped(4, t)[live])  # each row its own


def test_swapped_corners_mask_like_any_sensor_and_refuse_references(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(rollout, "_make_vector_env", lambda n, cfg, seed: StampArena(n))
    configs = np.zeros((3, 5))
    configs[:, 0] = 3
    inputs: list[tuple[np.ndarray, np.ndarray]] = []

    def record(scans: np.ndarray, present: np.ndarray) -> np.ndarray:
        inputs.append((scans.copy(), present.copy()))
        return np.zeros(len(scans), np.int64)

    res = ev.evaluate(record, configs=configs, sensors="robot+corner1", corners="swapped")
    pairing = np.asarray(res.meta["corner_partners"])
    scans, present = inputs[0]
    assert (present == [True, True, False]).all()
    assert (scans[:, 2] == 0).all()  # corner 2 left out: zeros, as without the swap
    np.testing.assert_array_equal(scans[:, 1, 0], 1000 + 10 * pairing)
    for reference in ("random", "scripted"):
        with pytest.raises(ev.EvalError, match="observes nothing"):
            ev.evaluate(reference, configs=configs, corners="swapped")
    with pytest.raises(ev.EvalError, match="corners='theirs'"):
        ev.evaluate(record, configs=configs, corners="theirs")


# --------------------------------------------------------------------------- the real arena


@pytest.fixture
def one_thread() -> Any:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _corner_reader(scans: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Acts on the corner scans alone: where each corner lidar's nearest return lies among its
    middle beams (the outer ones end on the walls beside it, the same for every start)."""
    middle = slice(32, 96)
    return (np.argmin(scans[:, 1, middle], axis=1) + 3 * np.argmin(scans[:, 2, middle], axis=1)) % 6


def _robot_reader(scans: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Acts on the robot's own scan alone (and would grip when the can is right in front)."""
    return np.where(scans[:, 0, 64] < 0.25, 6, np.argmin(scans[:, 0], axis=1) % 6)


class CornerNet(torch.nn.Module):
    """Q-values from the corner scans alone (every 18th beam of each corner, summed)."""

    def forward(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        beams = scans[:, 1, ::18] - scans[:, 2, ::18]  # (B, 8)
        return beams[:, :7] * torch.arange(1, 8, dtype=scans.dtype)


class RobotNet(torch.nn.Module):
    """Q-values from the robot's scan alone; the corner channels never enter."""

    def forward(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        return scans[:, 0, ::18][:, :7] * torch.arange(1, 8, dtype=scans.dtype)


def _acting(fn: Any, seen: list[np.ndarray]) -> Any:
    def act(scans: np.ndarray, present: np.ndarray) -> np.ndarray:
        actions = np.asarray(fn(scans, present))
        seen.append(actions.copy())
        return actions

    return act


def test_a_corner_reader_changes_with_swapped_corners_and_a_robot_reader_does_not() -> None:
    configs = ev.draw_configs(6, seed=31)
    runs: dict[tuple[str, str], tuple[Any, np.ndarray]] = {}
    for name, fn in (("corner", _corner_reader), ("robot", _robot_reader)):
        for corners in ("own", "swapped"):
            acts: list[np.ndarray] = []
            res = ev.evaluate(_acting(fn, acts), configs=configs, corners=corners)
            runs[name, corners] = (res, np.stack(acts))
    own, swapped = runs["corner", "own"], runs["corner", "swapped"]
    assert not np.array_equal(own[1], swapped[1])  # other corners, other actions
    assert not np.array_equal(own[0].returns, swapped[0].returns)  # and other outcomes
    own, swapped = runs["robot", "own"], runs["robot", "swapped"]
    np.testing.assert_array_equal(own[1], swapped[1])  # only the corners changed
    np.testing.assert_array_equal(own[0].returns, swapped[0].returns)
    np.testing.assert_array_equal(own[0].successes, swapped[0].successes)
    np.testing.assert_array_equal(own[0].final_distances, swapped[0].final_distances)


def test_networks_under_no_undo_see_the_swap_only_through_the_corners(one_thread: None) -> None:
    configs = ev.draw_configs(5, seed=32)
    out = {
        (name, corners): ev.evaluate(net, configs=configs, rule="no-undo", corners=corners)
        for name, net in (("corner", CornerNet()), ("robot", RobotNet()))
        for corners in ("own", "swapped")
    }
    assert out["corner", "own"].meta["action_rule"] == "no-undo"
    assert not np.array_equal(out["corner", "own"].returns, out["corner", "swapped"].returns)
    np.testing.assert_array_equal(out["robot", "own"].returns, out["robot", "swapped"].returns)
    np.testing.assert_array_equal(out["robot", "own"].lengths, out["robot", "swapped"].lengths)


# --------------------------------------------------------------------------- fusion eval


def _weights(path: Any) -> Any:
    net = make_q_network("late-acc", seed=0)
    model_weights.save(path, net, architecture="late-acc", version=1, learner_step=10)
    return path


def test_eval_cli_swapped_corners_names_its_rows_and_records_the_pairing(
    tmp_path: Any, one_thread: None
) -> None:
    cfg_file = tmp_path / "starts.json"
    ev.save_configs(cfg_file, ev.draw_configs(4, seed=33), seed=33)
    w = _weights(tmp_path / "late-acc.safetensors")
    base = ["eval", "--weights", str(w), "--starts", str(cfg_file), "--no-references"]
    args = [*base, "--rule", "no-undo", "--corners", "swapped", "--seed", "5"]
    res = CliRunner().invoke(app, [*args, "--out-dir", str(tmp_path / "evals"), "--json"])
    assert res.exit_code == 0, res.output
    record = json.loads(res.stdout)
    assert record["model"] == "late-acc+no-undo+swapped-corners"
    assert record["corners"] == "swapped" and record["corner_pairing"] == "derangement, seed 5"
    assert record["corner_partners"] == ev.corner_pairing(4, 5).tolist()
    assert record["action_rule"] == "no-undo"
    written = tmp_path / "evals" / "late-acc+no-undo+swapped-corners__all.json"
    assert json.loads(written.read_text()) == record
    assert " --corners swapped" in record["command"] and " --seed 5" in record["command"]
    # the record's command reproduces it
    again = CliRunner().invoke(app, [*shlex.split(record["command"])[1:], "--json"])
    assert again.exit_code == 0, again.output
    assert json.loads(again.stdout)["successes"] == record["successes"]
    assert json.loads(again.stdout)["returns"] == record["returns"]
    # the printed title says it
    shown = CliRunner().invoke(app, args)
    assert shown.exit_code == 0, shown.output
    assert "swapped-corners" in shown.stdout and "corners swapped" in shown.stdout
    # own corners: the row and the record as before
    plain = CliRunner().invoke(app, [*base, "--json"])
    assert plain.exit_code == 0, plain.output
    doc = json.loads(plain.stdout)
    assert doc["model"] == "late-acc" and "corners" not in doc and "--corners" not in doc["command"]


def test_eval_cli_refuses_a_bad_corners_value_one_start_and_a_reference(tmp_path: Any) -> None:
    cfg_file = tmp_path / "starts.json"
    ev.save_configs(cfg_file, ev.draw_configs(3, seed=34), seed=34)
    w = _weights(tmp_path / "late-acc.safetensors")
    base = ["eval", "--weights", str(w), "--starts", str(cfg_file), "--no-references"]
    bad = CliRunner().invoke(app, [*base, "--corners", "theirs"])
    assert bad.exit_code == 2 and "--corners" in bad.output and "theirs" in bad.output
    one = CliRunner().invoke(app, [*base, "--corners", "swapped", "--episodes", "1"])
    assert one.exit_code == 2 and "--corners swapped needs at least 2 starts" in one.output
    ref = CliRunner().invoke(app, ["eval", "--weights", "scripted", "--corners", "swapped"])
    assert ref.exit_code == 2 and "--corners swapped applies to a network" in ref.output


def test_eval_cli_swapped_corners_over_a_results_folder(
    tmp_path: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(rollout, "_make_vector_env", lambda n, cfg, seed: StampArena(n))
    cfg = np.zeros((3, 5))
    cfg[:, 0] = [2, 3, 4]
    cfg_file = tmp_path / "starts.json"
    ev.save_configs(cfg_file, cfg, seed=None)
    for s in (0, 1):
        run = tmp_path / "sweep" / "runs" / f"late-acc-s{s}"
        run.mkdir(parents=True)
        _weights(run / "policy.safetensors")
        (run / "summary.json").write_text(json.dumps({"architecture": "late-acc", "seed": s}))
    res = CliRunner().invoke(
        app,
        [
            "eval",
            "--weights",
            str(tmp_path / "sweep"),
            "--starts",
            str(cfg_file),
            "--no-references",
            "--rule",
            "no-undo",
            "--corners",
            "swapped",
            "--out-dir",
            str(tmp_path / "out"),
        ],
    )
    assert res.exit_code == 0, res.output
    names = sorted(p.name for p in (tmp_path / "out" / "evals").iterdir())
    assert names == [
        "late-acc+no-undo+swapped-corners__s0__all.json",
        "late-acc+no-undo+swapped-corners__s1__all.json",
    ]
    for name in names:
        doc = json.loads((tmp_path / "out" / "evals" / name).read_text())
        assert doc["corners"] == "swapped"
        assert doc["corner_partners"] == ev.corner_pairing(3, 0).tolist()  # one pairing for all
        assert "--corners swapped" in doc["command"]
