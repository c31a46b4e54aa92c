"""The policy node's action rule (robot.action_rule): greedy, or no-undo with a memory of one
action that an episode's end clears (fusionrl/robot/inference.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusionrl.core.spec import NUM_ACTIONS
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
