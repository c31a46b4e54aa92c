"""`fusion render` writes a GIF and a PNG; `fusion bench env --json` prints one JSON object."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from conftest import child_env, fusion_argv
from PIL import Image
from typer.testing import CliRunner

from fusionrl.app.cli import app


def test_render_writes_gif_and_png(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app,
        ["render", "--out-dir", str(tmp_path), "--seed", "3"],
        env={"FUSION_ARENA__MAX_EPISODE_STEPS": "12"},
    )
    assert result.exit_code == 0, result.output
    gif, png = tmp_path / "episode.gif", tmp_path / "episode.png"
    assert str(gif) in result.output and str(png) in result.output
    with Image.open(gif) as im:
        assert im.n_frames >= 2  # PIL merges identical frames (a blocked move)
    with Image.open(png) as im:
        assert im.size[0] > im.size[1] > 100


def test_render_rejects_an_unknown_backend(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app, ["render", "--out-dir", str(tmp_path), "--backend", "mujoco"], terminal_width=200
    )
    assert result.exit_code == 2
    assert "'--backend'" in result.output and "'mujoco' is not one of" in result.output
    assert "'pybullet', 'vector'" in result.output


@pytest.mark.integration
def test_bench_env_json_is_one_object() -> None:
    proc = subprocess.run(
        fusion_argv("bench", "env", "--json", "--duration-s", "0.05"),
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    cases = {(r["backend"], r["num_envs"]) for r in doc["results"]}
    assert cases >= {("pybullet", 1), ("vector", 1), ("vector", 16), ("vector", 64)}
    assert all(r["env_steps_per_cpu_s"] > 0 for r in doc["results"])
    assert len(doc["cpus"]) == 1


@pytest.mark.integration
def test_render_greedy_on_a_weights_file(tmp_path: Path) -> None:
    from fusionrl.models import make_q_network, weights

    path = tmp_path / "w.safetensors"
    weights.save(path, make_q_network("single"), architecture="single", version=3, learner_step=0)
    result = CliRunner().invoke(
        app,
        ["render", "--out-dir", str(tmp_path / "r"), "--weights", str(path)],
        env={"FUSION_ARENA__MAX_EPISODE_STEPS": "5"},
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "r" / "episode.gif").is_file()
    bad = CliRunner().invoke(app, ["render", "--weights", str(tmp_path / "missing")])
    assert bad.exit_code == 2 and "cannot load weights" in bad.output
