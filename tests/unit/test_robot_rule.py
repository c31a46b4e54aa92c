"""The policy node's action rule (robot.action_rule): greedy, or no-undo with a memory of one
action that an episode's end clears (fusionrl/robot/inference.py); a network that reads the
previous action fed the policy's own last choice, none after an episode's end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from fusionrl.core.spec import NUM_ACTIONS, PREV_ACTIONS, PREV_NONE
from fusionrl.robot.inference import TorchPolicy, _Rule, load_policy

CW_BEST = np.array([0, 0, 0, 0, 1.0, 0.9, -1], dtype=np.float32)
CCW_BEST = np.array([0, 0, 0, 0, 0.9, 1.0, -1], dtype=np.float32)


def test_no_undo_keeps_turning_where_greedy_turns_back_and_forgets_at_an_episode_end() -> None:
    greedy, ruled = _Rule("greedy"), _Rule("no-undo")
    assert [greedy.act(q) for q in (CW_BEST, CCW_BEST, CW_BEST)] == [4, 5, 4]
    assert [ruled.act(q) for q in (CW_BEST, CCW_BEST, CW_BEST)] == [4, 4, 4]
    ruled.new_episode()  # the next episode's first move follows nothing
    assert ruled.act(CCW_BEST) == 5 and ruled.act(CW_BEST) == 5
    with pytest.raises(ValueError, match="action rule 'sticky'"):
        _Rule("sticky")


def test_a_weights_file_acts_under_its_rule(tmp_path: Path) -> None:
    from fusionrl.core.action_rule import choose
    from fusionrl.models import make_q_network
    from fusionrl.models.policy import q_values
    from fusionrl.models.weights import save

    net = make_q_network("late-acc", seed=5).eval()
    path = save(tmp_path / "p.safetensors", net, architecture="late-acc", version=1, learner_step=0)
    rng = np.random.default_rng(0)
    obs = [(rng.uniform(0, 3, (3, 128)).astype(np.float32), np.ones(3, bool)) for _ in range(20)]
    policy = load_policy(path, "no-undo")
    assert isinstance(policy, TorchPolicy)
    last = -1
    for scans, present in obs:
        q = q_values(net, scans[None], present[None])
        assert policy(scans, present) == choose(q, np.array([last]), rule="no-undo")[0]
        last = int(choose(q, np.array([last]), rule="no-undo")[0])
    plain = load_policy(path)
    for scans, present in obs:
        q = q_values(net, scans[None], present[None])
        assert plain(scans, present) == int(q.argmax()) < NUM_ACTIONS


def test_a_bad_rule_in_the_settings_fails_naming_the_field() -> None:
    from fusionrl.robot.config import build_config

    with pytest.raises(ValueError, match=r"robot\.action_rule: .*\(got 'sticky'\)"):
        build_config({"action_rule": "sticky"})
    assert build_config({"action_rule": "no-undo"}).action_rule == "no-undo"


def test_the_robot_side_refuses_a_rule_that_needs_to_know_what_each_move_did() -> None:
    with pytest.raises(ValueError, match="no-loop .*needs to know whether each move"):
        _Rule("no-loop")


# ------------------------------------------------------------------ the previous action input


def _prev_net(seed: int = 0) -> torch.nn.Module:
    """A late-acc-prev network whose actions depend on the previous action often (its one-hot
    columns of fc1 scaled up), so that a wrong or missing feed changes them."""
    from fusionrl.models import make_q_network

    net = make_q_network("late-acc-prev", seed=seed).eval()
    with torch.no_grad():
        net.fc1.weight[:, -PREV_ACTIONS:] *= 10
    return net


def _observations(n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        present = np.array([True, i % 2 == 0, i % 3 != 0])
        scans = rng.uniform(0, 3, (3, 128)).astype(np.float32) * present[:, None]
        out.append((scans, present))
    return out


def _argmax(net: torch.nn.Module, scans: np.ndarray, present: np.ndarray, prev: int) -> int:
    from fusionrl.models.policy import q_values

    q = q_values(net, scans[None], present[None], prev_action=np.array([prev]))
    return int(q.argmax())


@pytest.mark.parametrize("runtime", ["torch", "onnx", "onnx-float"])
def test_a_policy_whose_network_reads_the_previous_action_feeds_its_own_last_one(
    tmp_path: Path, runtime: str
) -> None:
    from fusionrl.models.weights import save

    net = _prev_net()
    path = save(
        tmp_path / "p.safetensors", net, architecture="late-acc-prev", version=1, learner_step=0
    )
    if runtime != "torch":
        from fusionrl.models.export import export_onnx

        path = tmp_path / "p.onnx"
        export_onnx(net, path, present_dtype="float" if runtime == "onnx-float" else "bool")
    policy = load_policy(path)
    assert policy.kind == runtime.split("-")[0] and policy.takes_prev_action
    assert policy.rule == "greedy" and "reads the previous action" in policy.describe()
    obs = _observations(24)
    prev, chosen, blind = PREV_NONE, [], []
    for scans, present in obs:
        want = _argmax(net, scans, present, prev)  # PREV_NONE at the first call
        assert policy(scans, present) == want
        chosen.append(want)
        blind.append(_argmax(net, scans, present, PREV_NONE))
        prev = want
    assert chosen != blind  # the feed mattered: always PREV_NONE would have acted otherwise
    # new_episode: the next call follows nothing again; an observation where that matters
    last = chosen[-1]
    scans, present = next(
        (s, p)
        for s, p in _observations(50, seed=1)
        if _argmax(net, s, p, PREV_NONE) != _argmax(net, s, p, last)
    )
    policy.new_episode()
    assert policy(scans, present) == _argmax(net, scans, present, PREV_NONE)


def test_the_previous_action_input_and_the_no_undo_memory_are_kept_apart(tmp_path: Path) -> None:
    from fusionrl.core.action_rule import choose
    from fusionrl.models.policy import q_values
    from fusionrl.models.weights import save

    net = _prev_net(1)
    path = save(
        tmp_path / "p.safetensors", net, architecture="late-acc-prev", version=1, learner_step=0
    )
    policy = load_policy(path, "no-undo")
    assert isinstance(policy, TorchPolicy) and policy.prev_action == PREV_NONE
    assert policy.last == -1
    prev, last = PREV_NONE, -1
    for scans, present in _observations(20, seed=2):
        q = q_values(net, scans[None], present[None], prev_action=np.array([prev]))
        want = int(choose(q, np.array([last]), rule="no-undo")[0])
        assert policy(scans, present) == want
        assert policy.prev_action == want and policy.last == want
        prev = last = want
    policy.new_episode()  # both go, each to its own "none"
    assert (policy.prev_action, policy.last) == (PREV_NONE, -1)


def test_a_table_i_policy_reads_no_previous_action_and_a_model_missing_the_input_is_refused(
    tmp_path: Path,
) -> None:
    from fusionrl.models import make_q_network
    from fusionrl.models.export import export_onnx, with_metadata

    plain = tmp_path / "plain.onnx"
    export_onnx(make_q_network("late-acc", seed=0), plain)
    policy = load_policy(plain)
    assert not policy.takes_prev_action and "previous action" not in policy.describe()
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(with_metadata(plain.read_bytes(), {"needs_prev_action": "1"}))
    with pytest.raises(ValueError, match=r"bad.onnx: metadata needs_prev_action .* no prev_action"):
        load_policy(bad)


def test_the_crosscheck_feeds_each_episode_its_own_previous_action(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``fusion robot crosscheck`` runs fusion eval's rollout: each call is the next step of
    every episode, so each row gets its own choice of the step before (none at the first)."""
    import fusionrl.evaluation as evaluation
    from fusionrl.models.policy import q_values
    from fusionrl.models.weights import save
    from fusionrl.robot.table import crosscheck

    net = _prev_net(2)
    path = save(
        tmp_path / "p.safetensors", net, architecture="late-acc-prev", version=1, learner_step=0
    )
    steps = [_observations(6, seed=s) for s in range(5)]  # 5 steps of 6 episodes
    got: list[np.ndarray] = []

    class _Result:
        def summary(self) -> dict[str, float]:
            return {"steps": float(len(got))}

    def fake_evaluate(act: object, *, configs: object) -> _Result:
        for step in steps:
            scans = np.stack([s for s, _ in step])
            present = np.stack([p for _, p in step])
            got.append(np.asarray(act(scans, present)))  # type: ignore[operator]
        return _Result()

    monkeypatch.setattr(evaluation, "evaluate", fake_evaluate)
    monkeypatch.setattr(evaluation, "load_configs", lambda: None)
    assert crosscheck(path, loss=0.0, seeds=1) == [{"steps": 5.0}]
    prev = np.full(6, PREV_NONE)
    blind = []
    for step, actions in zip(steps, got, strict=True):
        scans = np.stack([s for s, _ in step])
        present = np.stack([p for _, p in step])
        q = q_values(net, scans, present, prev_action=prev)
        np.testing.assert_array_equal(actions, q.argmax(axis=1))
        blind.append(q_values(net, scans, present, prev_action=np.full(6, PREV_NONE)).argmax(1))
        prev = actions
    assert not np.array_equal(np.stack(got), np.stack(blind))  # the feed mattered


def test_the_inference_bench_runs_both_runtimes_under_the_recorded_rule(tmp_path: Path) -> None:
    from fusionrl.models import make_q_network
    from fusionrl.models.weights import save
    from fusionrl.robot.bench import bench_inference

    path = tmp_path / "rule.safetensors"
    save(
        path,
        make_q_network("single", seed=3),
        architecture="single",
        version=1,
        learner_step=1,
        action_rule="no-undo",
    )
    got = bench_inference(path, calls=300)
    assert got["same_actions"] == 1.0
