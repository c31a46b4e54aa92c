"""The read-out of the can's side (fusion readout): the states are behind starts (only the
corner lidars see the can), the held-out accuracy finds a side that the features hold and not
one they lack, and the command reports both figures for a weights file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from typer.testing import CliRunner

from fusionrl.app.cli import app
from fusionrl.app.readout import _held_out_accuracy, _turns_towards, behind_states
from fusionrl.app.report.strata import start_strata
from fusionrl.models import make_q_network
from fusionrl.models import weights as model_weights


def test_the_states_are_behind_starts_with_both_sides() -> None:
    scans, present, left = behind_states(60, seed=3)
    assert scans.shape == (60, 3, 128) and present.all()
    assert 0.2 < left.mean() < 0.8


def test_the_read_out_finds_what_the_features_hold_and_not_what_they_lack() -> None:
    rng = np.random.default_rng(0)
    y = rng.random(400) < 0.5
    noise = torch.from_numpy(rng.normal(size=(400, 16)))
    holds = noise.clone()
    holds[:, 3] += torch.from_numpy(np.where(y, 2.0, -2.0))
    assert _held_out_accuracy(holds, y) > 0.9
    assert _held_out_accuracy(noise, y) < 0.65


def test_the_command_reads_out_a_weights_file(tmp_path: Path) -> None:
    torch.manual_seed(0)
    net = make_q_network("late-acc")
    path = tmp_path / "w.safetensors"
    path.write_bytes(
        model_weights.to_bytes(net, architecture="late-acc", version=1, learner_step=0)
    )
    res = CliRunner().invoke(app, ["readout", "--weights", str(path), "--states", "200", "--json"])
    assert res.exit_code == 0, res.output
    row = json.loads(res.stdout)["readouts"][0]
    assert row["architecture"] == "late-acc" and row["states"] == 200
    for key in (
        "accuracy",
        "accuracy_without_corners",
        "majority",
        "turns_towards",
        "turns_towards_without_corners",
    ):
        assert 0.0 <= row[key] <= 1.0
    bad = CliRunner().invoke(app, ["readout", "--weights", str(tmp_path / "nope")])
    assert bad.exit_code == 2 and "--weights" in bad.output


def test_behind_means_the_strata_say_so() -> None:
    from fusionrl.evaluation import draw_configs

    configs = draw_configs(40, 11)
    labels = start_strata(configs)
    assert set(labels) <= {"seen", "hidden", "behind"} and (labels == "behind").any()


class _TurnsByTheFirstRay(torch.nn.Module):
    """Q-values that turn ccw when the robot lidar's first ray is short, cw otherwise."""

    def forward(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        q = torch.zeros(scans.shape[0], 7)
        short = scans[:, 0, 0] < 1.0
        q[:, 5] = short.float()  # rotate_ccw
        q[:, 4] = (~short).float()  # rotate_cw
        return q


def test_turns_towards_scores_the_policy_s_turn_against_the_can_s_side() -> None:
    scans = np.full((4, 3, 128), 2.0, np.float32)
    scans[:2, 0, 0] = 0.5  # rows 0, 1 turn ccw; rows 2, 3 turn cw
    present = np.ones((4, 3), bool)
    left = np.array([True, False, False, False])  # ccw is towards for row 0 only; cw for 1-3
    assert _turns_towards(_TurnsByTheFirstRay(), scans, present, left) == 0.75
