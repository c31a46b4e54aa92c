"""``fusion robot``'s options fail at start naming the field, and both policy runtimes act alike."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fusionrl.app.cli import app


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An acc-dp network of the test's own (results/ is rewritten by a reproduction)."""
    from fusionrl.models import make_q_network
    from fusionrl.models.weights import save

    path = tmp_path_factory.mktemp("robot") / "acc-dp.safetensors"
    return save(
        path, make_q_network("acc-dp", seed=1), architecture="acc-dp", version=1, learner_step=0
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--loss", "corner1=1.5"], "robot.links.corner1.loss"),
        (["--loss", "robot=0.1"], "wired"),
        (["--outage", "corners=7"], "corners=OUTAGE_EVERY_S:OUTAGE_S"),
        (["--wait-s", "0.3"], "wait_s (0.3) must be shorter than tick_s"),
        (["--max-age-s", "-1"], "robot.max_age_s"),
    ],
)
def test_bad_values_fail_before_anything_starts(
    args: list[str], message: str, weights: Path
) -> None:
    result = CliRunner().invoke(app, ["robot", "--weights", str(weights), *args])
    assert result.exit_code == 2, result.output
    assert message in result.output


def test_a_missing_or_foreign_policy_file_fails_at_start(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["robot", "--weights", str(tmp_path / "none.onnx")])
    assert result.exit_code == 2 and "no such file" in result.output
    bad = tmp_path / "w.onnx"
    bad.write_bytes(b"not a graph")
    result = CliRunner().invoke(app, ["robot", "--weights", str(bad)])
    assert result.exit_code == 2 and "not an ONNX model" in result.output
    result = CliRunner().invoke(app, ["robot"])
    assert result.exit_code == 2 and "--weights" in result.output
    result = CliRunner().invoke(app, ["robot", "sensor", "--sensor", "corner3"])
    assert result.exit_code == 2 and "corner3" in result.output


def test_onnx_and_torch_policies_choose_the_same_actions(tmp_path: Path, weights: Path) -> None:
    from fusionrl.models.export import export_onnx
    from fusionrl.models.weights import build, load
    from fusionrl.robot.inference import load_policy

    onnx = tmp_path / "acc-dp.onnx"
    export_onnx(build(load(weights)), onnx)
    runtimes = [load_policy(onnx), load_policy(weights)]
    assert [r.kind for r in runtimes] == ["onnx", "torch"]
    rng = np.random.default_rng(0)
    for i in range(20):
        scans = (rng.random((3, 128)) * 5.6).astype(np.float32)
        present = np.array([True, i % 2 == 0, i % 3 == 0])
        scans[~present] = 0
        acts = {r(scans, present) for r in runtimes}
        assert len(acts) == 1 and 0 <= acts.pop() < 7


def test_the_link_options_are_one_set_that_a_part_receives_as_forwarded() -> None:
    """What the launcher forwards to a part (``_forward``) parses back, in that part, into the
    same LinkOptions: the four commands share one set of options."""
    import typer

    from fusionrl.robot.cli import LinkOptions, _forward, with_link_options

    got: list[LinkOptions] = []
    part = typer.Typer()

    @part.command()
    @with_link_options
    def node(link: LinkOptions = LinkOptions()) -> None:
        got.append(link)

    sent = LinkOptions(
        tick_s=0.2,
        wait_s=0.05,
        lockstep=False,
        seed=7,
        loss=["corner1=0.3"],
        burst=["corners=0.1:0.5"],
        delay=["corner2=0.02"],
        outage=["corner1=5:1"],
    )
    result = CliRunner().invoke(part, _forward(**sent.values()))
    assert result.exit_code == 0, result.output
    assert got == [sent]
    assert "--realtime" in _forward(**sent.values())
    result = CliRunner().invoke(part, [])
    assert result.exit_code == 0 and got[-1] == LinkOptions()


def test_the_robot_section_reads_toml_env_and_set_under_the_options(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """defaults < TOML [robot] < FUSION_ROBOT__* < --set robot.* < the command's options, a
    link option over that corner's fields of the section only."""
    from fusionrl.core.options import settings_or_exit
    from fusionrl.robot.cli import LinkOptions

    cfg = tmp_path / "robot.toml"
    cfg.write_text(
        "[robot]\ntick_s = 0.2\nwait_s = 0.1\nseed = 4\nstats_period_s = 3.0\n"
        "[robot.links.corner1]\nloss = 0.5\ndelay_s = 0.02\n"
    )
    monkeypatch.setenv("FUSION_ROBOT__SEED", "5")  # env over the file
    monkeypatch.setenv("FUSION_ROBOT_WEIGHTS", "acc-dp.onnx")  # a compose variable: ignored
    settings = settings_or_exit(cfg, sets=["robot.stats_period_s=2.0", "robot.max_age_s=0.15"])
    robot = LinkOptions(tick_s=0.3, loss=["corner1=0.1"]).config(settings.robot)
    assert (robot.tick_s, robot.wait_s, robot.seed) == (0.3, 0.1, 5)
    assert (robot.stats_period_s, robot.max_age_s) == (2.0, 0.15)
    assert (robot.links["corner1"].loss, robot.links["corner1"].delay_s) == (0.1, 0.02)
    assert robot.links["corner2"].loss == 0.0


def test_a_bad_robot_setting_fails_at_start_naming_it(tmp_path: Path, weights: Path) -> None:
    cfg = tmp_path / "robot.toml"
    cfg.write_text("[robot]\ntick_ms = 100\n")
    result = CliRunner().invoke(app, ["robot", "--weights", str(weights), "--config", str(cfg)])
    assert result.exit_code == 2
    assert "robot.tick_ms" in result.stderr
