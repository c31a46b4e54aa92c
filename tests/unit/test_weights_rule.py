"""The action rule recorded with the weights (safetensors metadata, the ONNX model's
metadata_props) and used by default: fusion eval, the robot side, the end of a run."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import save as st_save
from typer.testing import CliRunner

from fusionrl.core.action_rule import ACTION_RULES, resolve_rule
from fusionrl.models import make_q_network
from fusionrl.models import weights as w

REPO = Path(__file__).resolve().parents[2]
SHIPPED = sorted((REPO / "results").glob("*.safetensors"))


def _net(seed: int = 0, arch: str = "late-acc") -> torch.nn.Module:
    return make_q_network(arch, seed=seed)


def _bytes(rule: str | None = None, seed: int = 0) -> bytes:
    return w.to_bytes(
        _net(seed), architecture="late-acc", version=3, learner_step=30, action_rule=rule
    )


def _body(data: bytes) -> bytes:
    (n,) = struct.unpack("<Q", data[:8])
    return data[8 + n :]


# ------------------------------------------------------------------ resolve_rule


def test_resolve_rule_prefers_the_given_rule_then_the_recorded_one_then_greedy() -> None:
    assert resolve_rule("greedy", "no-undo") == ("greedy", "command line")
    assert resolve_rule("no-undo", None, given_by="robot.action_rule") == (
        "no-undo",
        "robot.action_rule",
    )
    assert resolve_rule(None, "no-undo") == ("no-undo", "weights")
    assert resolve_rule(None, None) == ("greedy", "default")
    with pytest.raises(ValueError, match="action rule 'sticky'"):
        resolve_rule("sticky", None)
    with pytest.raises(ValueError, match="action rule 'sticky'"):
        resolve_rule(None, "sticky")


# ------------------------------------------------------------------ the weights file


@pytest.mark.parametrize("rule", ACTION_RULES)
def test_the_rule_round_trips_through_bytes_and_files(rule: str, tmp_path: Path) -> None:
    loaded = w.from_bytes(_bytes(rule))
    assert loaded.action_rule == rule and loaded.metadata["action_rule"] == rule
    assert (loaded.version, loaded.learner_step) == (3, 30)
    path = w.save(
        tmp_path / "p.safetensors",
        _net(),
        architecture="late-acc",
        version=1,
        learner_step=2,
        action_rule=rule,
    )
    assert w.load(path).action_rule == rule
    assert w.read_action_rule(path) == rule


def test_files_without_the_field_load_with_none(tmp_path: Path) -> None:
    loaded = w.from_bytes(_bytes())
    assert loaded.action_rule is None and "action_rule" not in loaded.metadata
    path = w.save(
        tmp_path / "old.safetensors", _net(), architecture="late-acc", version=1, learner_step=0
    )
    assert w.load(path).action_rule is None and w.read_action_rule(path) is None


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_the_shipped_weights_record_no_rule_and_still_load(path: Path) -> None:
    loaded = w.load(path)
    assert loaded.action_rule is None
    assert w.read_action_rule(path) is None
    w.build(loaded)  # the network as before


def test_a_bad_rule_fails_naming_the_field(tmp_path: Path) -> None:
    with pytest.raises(w.WeightsError, match=r"action_rule: action rule 'sticky'"):
        _bytes("sticky")
    # a file whose metadata says something else (written by hand)
    good = w.from_bytes(_bytes())
    meta = {**good.metadata, "action_rule": "sticky"}
    bad = st_save({k: v.contiguous() for k, v in good.state_dict.items()}, metadata=meta)
    with pytest.raises(
        w.WeightsError, match=r"action_rule must be one of greedy, no-undo, no-loop, found 'sticky'"
    ):
        w.from_bytes(bad)
    path = tmp_path / "bad.safetensors"
    path.write_bytes(bad)
    with pytest.raises(w.WeightsError, match=rf"{path.name}: .*action_rule must be one of"):
        w.load(path)
    with pytest.raises(w.WeightsError, match=rf"{path.name}: .*action_rule must be one of"):
        w.read_action_rule(path)
    with pytest.raises(w.WeightsError, match="action_rule"):
        w.with_action_rule(_bytes(), "sticky")


def test_with_action_rule_changes_only_the_field() -> None:
    plain = _bytes(seed=4)
    stamped = w.with_action_rule(plain, "no-undo")
    assert _body(stamped) == _body(plain)  # the tensors' bytes as they were
    before, after = w.from_bytes(plain), w.from_bytes(stamped)
    assert after.action_rule == "no-undo"
    assert {k: v for k, v in after.metadata.items() if k != "action_rule"} == before.metadata
    for name, tensor in before.state_dict.items():
        assert torch.equal(after.state_dict[name], tensor)
    assert w.with_action_rule(stamped, "no-undo") == stamped  # already so: the same bytes
    again = w.with_action_rule(stamped, "greedy")
    assert w.from_bytes(again).action_rule == "greedy" and _body(again) == _body(plain)
    cleared = w.with_action_rule(stamped, None)
    assert w.from_bytes(cleared).action_rule is None
    assert w.from_bytes(cleared).metadata == before.metadata
    (n,) = struct.unpack("<Q", stamped[:8])
    assert n % 8 == 0  # the header padded as safetensors pads it
    with pytest.raises(w.WeightsError, match="not fusionrl weights|corrupt"):
        w.with_action_rule(b"not weights at all, not at all", "greedy")


def test_stamp_action_rule_rewrites_a_file_in_place(tmp_path: Path) -> None:
    path = w.save(
        tmp_path / "p.safetensors", _net(1), architecture="late-acc", version=7, learner_step=70
    )
    old = path.read_bytes()
    assert w.stamp_action_rule(path, "no-undo") == path
    loaded = w.load(path)
    assert loaded.action_rule == "no-undo" and loaded.version == 7 and loaded.learner_step == 70
    assert _body(path.read_bytes()) == _body(old)
    missing = tmp_path / "missing.safetensors"
    with pytest.raises(w.WeightsError, match="cannot read weights file"):
        w.stamp_action_rule(missing, "greedy")


# ------------------------------------------------------------------ ONNX


def test_onnx_export_carries_the_rule_in_its_metadata(tmp_path: Path) -> None:
    import onnxruntime as ort

    from fusionrl.models.export import export_onnx, metadata

    net = _net(2, "single")
    ruled = export_onnx(net, tmp_path / "r.onnx", action_rule="no-undo")
    assert metadata(ruled) == {"action_rule": "no-undo"}
    assert (tmp_path / "r.onnx").read_bytes() == ruled
    sess = ort.InferenceSession(ruled, providers=["CPUExecutionProvider"])
    assert sess.get_modelmeta().custom_metadata_map["action_rule"] == "no-undo"
    assert "action_rule" not in metadata(export_onnx(net))
    with pytest.raises(ValueError, match="action rule 'sticky'"):
        export_onnx(net, action_rule="sticky")


def test_fusion_export_writes_the_weights_rule(tmp_path: Path) -> None:
    from fusionrl.app.cli import app
    from fusionrl.models.export import metadata

    stamped = w.save(
        tmp_path / "s.safetensors",
        _net(3, "late-conv"),
        architecture="late-conv",
        version=1,
        learner_step=1,
        action_rule="no-undo",
    )
    plain = w.save(
        tmp_path / "p.safetensors",
        _net(3, "late-conv"),
        architecture="late-conv",
        version=1,
        learner_step=1,
    )
    for weights, expected in ((stamped, {"action_rule": "no-undo"}), (plain, {})):
        out = tmp_path / f"{weights.stem}.onnx"
        res = CliRunner().invoke(app, ["export", "--weights", str(weights), "--onnx", str(out)])
        assert res.exit_code == 0, res.output
        assert {
            k: v for k, v in metadata(out.read_bytes()).items() if k == "action_rule"
        } == expected
    assert (
        "action rule no-undo"
        in CliRunner()
        .invoke(app, ["export", "--weights", str(stamped), "--onnx", str(tmp_path / "x.onnx")])
        .output
    )


# ------------------------------------------------------------------ the robot side


def test_robot_config_defaults_to_the_weights_rule(tmp_path: Path) -> None:
    from fusionrl.core.action_rule import choose
    from fusionrl.models.export import export_onnx
    from fusionrl.models.policy import q_values
    from fusionrl.robot.config import build_config
    from fusionrl.robot.inference import SOURCE_SETTINGS, load_policy

    assert build_config({}).action_rule is None  # the weights' rule, else greedy
    assert build_config({"action_rule": "greedy"}).action_rule == "greedy"
    net = _net(5).eval()
    stamped = w.save(
        tmp_path / "s.safetensors",
        net,
        architecture="late-acc",
        version=1,
        learner_step=0,
        action_rule="no-undo",
    )
    plain = w.save(
        tmp_path / "p.safetensors", net, architecture="late-acc", version=1, learner_step=0
    )
    onnx = tmp_path / "s.onnx"
    export_onnx(net, onnx, action_rule="no-undo")
    cases = [
        (stamped, None, ("no-undo", "weights")),
        (onnx, None, ("no-undo", "weights")),
        (stamped, "greedy", ("greedy", SOURCE_SETTINGS)),
        (onnx, "greedy", ("greedy", SOURCE_SETTINGS)),
        (plain, None, ("greedy", "default")),
        (plain, "no-undo", ("no-undo", SOURCE_SETTINGS)),
    ]
    for path, given, expected in cases:
        policy = load_policy(path, build_config({"action_rule": given}).action_rule)
        assert (policy.rule, policy.rule_source) == expected, (path.name, given)
        assert expected[0] in policy.describe()
    assert "recorded in the policy file" in load_policy(stamped).describe()
    assert "records none" in load_policy(plain).describe()
    # the stamped file acts under no-undo: its moves are choose(no-undo)'s
    policy = load_policy(stamped)
    rng = np.random.default_rng(1)
    last = -1
    for _ in range(15):
        scans, present = rng.uniform(0, 3, (3, 128)).astype(np.float32), np.ones(3, bool)
        want = int(
            choose(q_values(net, scans[None], present[None]), np.array([last]), rule="no-undo")[0]
        )
        assert policy(scans, present) == want
        last = want


def test_an_onnx_model_with_a_bad_rule_is_refused_naming_the_field(tmp_path: Path) -> None:
    from fusionrl.models.export import export_onnx, with_metadata
    from fusionrl.robot.inference import load_policy

    bad = tmp_path / "bad.onnx"
    bad.write_bytes(with_metadata(export_onnx(_net(0, "single")), {"action_rule": "sticky"}))
    with pytest.raises(ValueError, match=r"bad.onnx: metadata action_rule: action rule 'sticky'"):
        load_policy(bad)
    assert load_policy(bad, "greedy").rule == "greedy"  # the settings' rule is checked instead


def test_policy_node_stats_say_which_rule() -> None:
    from fusionrl.robot.policy_node import _Inbox, _Stats

    rec = _Stats(rule="no-undo", rule_source="weights").record(_Inbox(0.1), "torch")
    assert rec["policy/action_rule"] == "no-undo" and rec["policy/action_rule_source"] == "weights"


# ------------------------------------------------------------------ fusion eval


def _eval(args: list[str]) -> dict:
    from fusionrl.app.cli import app

    res = CliRunner().invoke(app, ["eval", "--episodes", "3", "--no-references", "--json", *args])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def test_eval_acts_under_the_weights_rule_unless_told(tmp_path: Path) -> None:
    from fusionrl.evaluation import evaluate, load_configs

    net = _net(7)  # a network whose three episodes differ under the two rules
    stamped = w.save(
        tmp_path / "m.safetensors",
        net,
        architecture="late-acc",
        version=1,
        learner_step=0,
        action_rule="no-undo",
    )
    starts = load_configs()[:3]
    ruled = evaluate(str(stamped), configs=starts, rule="no-undo")
    record = _eval(["--weights", str(stamped)])
    assert (record["action_rule"], record["action_rule_source"]) == ("no-undo", "weights")
    assert record["model"] == "m+no-undo"  # a rule other than greedy names the row
    assert " --rule no-undo" in record["command"]
    assert record["returns"] == pytest.approx(ruled.returns.tolist())
    told = _eval(["--weights", str(stamped), "--rule", "greedy"])
    assert (told["action_rule"], told["action_rule_source"]) == ("greedy", "command line")
    assert told["model"] == "m" and " --rule greedy" in told["command"]
    greedy = evaluate(str(stamped), configs=starts, rule="greedy")
    assert told["returns"] == pytest.approx(greedy.returns.tolist())
    assert not np.allclose(greedy.returns, ruled.returns)  # so the returns tell the rules apart


def test_eval_of_unstamped_shipped_weights_is_greedy_as_before() -> None:
    from fusionrl.evaluation import evaluate, load_configs

    shipped = REPO / "results" / "late-acc.safetensors"
    record = _eval(["--weights", str(shipped)])
    assert (record["action_rule"], record["action_rule_source"]) == ("greedy", "default")
    assert record["model"] == "late-acc"
    before = evaluate(str(shipped), configs=load_configs()[:3], rule="greedy")
    assert record["returns"] == pytest.approx(before.returns.tolist())


def test_eval_rule_option_is_checked_at_start() -> None:
    from typing import get_args

    from fusionrl.app.cli import app
    from fusionrl.app.eval_cli import RuleChoice

    assert get_args(RuleChoice) == ("auto", *ACTION_RULES)  # the choices follow the rules

    bad = CliRunner().invoke(app, ["eval", "--weights", "random", "--rule", "sticky"])
    assert bad.exit_code == 2 and "--rule" in bad.output
    random = CliRunner().invoke(app, ["eval", "--weights", "random", "--rule", "no-undo"])
    assert random.exit_code == 2 and "applies to a network" in random.output
    plain = _eval(["--weights", "random"])  # auto: no rule for a reference
    assert "action_rule_source" not in plain and " --rule" not in plain["command"]


def test_eval_of_a_results_folder_uses_each_files_own_rule(tmp_path: Path) -> None:
    results = tmp_path / "sweep"
    for seed, rule in ((0, "no-undo"), (1, None)):
        run = results / "runs" / f"late-acc-s{seed}"
        run.mkdir(parents=True)
        w.save(
            run / "policy.safetensors",
            _net(seed),
            architecture="late-acc",
            version=1,
            learner_step=1,
            action_rule=rule,
        )
        (run / "summary.json").write_text(json.dumps({"architecture": "late-acc", "seed": seed}))
    auto = _eval(["--weights", str(results), "--out-dir", str(tmp_path / "auto")])["evaluations"]
    by_seed = {r["train_seed"]: r for r in auto}
    assert (by_seed[0]["model"], by_seed[0]["action_rule_source"]) == (
        "late-acc+no-undo",
        "weights",
    )
    assert (by_seed[1]["model"], by_seed[1]["action_rule_source"]) == ("late-acc", "default")
    assert sorted(p.name for p in (tmp_path / "auto" / "evals").iterdir()) == [
        "late-acc+no-undo__s0__all.json",
        "late-acc__s1__all.json",
    ]
    told = _eval(["--weights", str(results), "--out-dir", str(tmp_path / "g"), "--rule", "greedy"])
    assert {
        (r["model"], r["action_rule"], r["action_rule_source"]) for r in told["evaluations"]
    } == {("late-acc", "greedy", "command line")}


# ------------------------------------------------------------------ the end of a run


def test_finish_run_stamps_the_delivered_weights_with_the_runs_rule(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from rich.console import Console

    from fusionrl.app import summary as summary_mod
    from fusionrl.app.supervisor import RunResult
    from fusionrl.core.config import Settings

    monkeypatch.setattr(summary_mod, "_record", lambda *a, **k: None)  # no episode GIF here
    assert Settings().cluster.action_rule == "greedy"  # make run's headline: greedy
    for rule in ACTION_RULES:
        ckpt = tmp_path / rule / "checkpoints"
        best = w.save(
            ckpt / "best.safetensors", _net(1), architecture="late-acc", version=2, learner_step=5
        )
        final = w.save(
            ckpt / "policy.safetensors", _net(2), architecture="late-acc", version=3, learner_step=9
        )
        result = RunResult(
            reason="budget",
            wall_s=1.0,
            learner_steps=9,
            env_steps=10,
            restarts={},
            exit_codes={},
            policy_path=final,
            stats_path=tmp_path / "none.jsonl",
            endpoint="tcp/127.0.0.1:1",
            best_path=best,
        )
        settings = Settings(cluster={"action_rule": rule})
        doc = summary_mod.finish_run(
            settings, result, run_dir=tmp_path / rule, console=Console(record=True), evaluate=False
        )
        assert w.load(best).action_rule == rule and w.load(final).action_rule == rule
        assert (w.load(best).version, w.load(final).version) == (2, 3)
        assert doc["action_rule"] == rule
        assert doc["action_rule_recorded_in"] == [str(best), str(final)]


def test_a_bad_run_rule_fails_naming_the_setting_and_a_bad_file_is_only_reported(
    tmp_path: Path,
) -> None:
    from rich.console import Console

    from fusionrl.app.summary import stamp_rule
    from fusionrl.core.config import Settings

    with pytest.raises(ValueError, match=r"cluster\.action_rule|action_rule"):
        Settings(cluster={"action_rule": "sticky"})
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"junk")
    good = w.save(
        tmp_path / "g.safetensors", _net(), architecture="late-acc", version=1, learner_step=0
    )
    console = Console(record=True, width=200)
    assert stamp_rule([junk, None, good], "no-undo", console) == [str(good)]
    assert "action rule not recorded in" in console.export_text()
    assert junk.read_bytes() == b"junk" and w.load(good).action_rule == "no-undo"
