"""Following docker-compose.yml's own words never breaks the CLI: with every variable that the
file reads (``${NAME...}``) or names in its comments exported, `fusion monitor --once --json`
against a real router and `fusion train --help` run, and the variables that are settings
(FUSION_PRESET) still take effect."""

from __future__ import annotations

import json
import re
import subprocess

import pytest
from conftest import REPO, child_env, fusion_argv

pytestmark = pytest.mark.integration

# A value of the documented kind for the variables whose value is checked somewhere.
VALUES = {
    "FUSION_PRESET": "quality",
    "FUSION_ROUTER_PORT": "7447",
    "FUSION_TENSORBOARD_PORT": "6006",
    "FUSION_ROUTER_BIND": "0.0.0.0",
    "FUSION_ROBOT_CORNER1_LOSS": "0.3",
}


def documented_variables() -> dict[str, str]:
    """Every variable the compose file interpolates or its comments name (not the
    FUSION_<SECTION>__<FIELD> settings it sets inside the containers itself)."""
    text = (REPO / "docker-compose.yml").read_text()
    names = set(re.findall(r"\$\{([A-Z][A-Z0-9_]*)", text))
    comments = "\n".join(line.split("#", 1)[1] for line in text.splitlines() if "#" in line)
    names |= {n for n in re.findall(r"\b(FUSION_[A-Z0-9_]*[A-Z0-9])\b", comments) if "__" not in n}
    return {n: VALUES.get(n, "exp1") for n in sorted(names)}


def test_the_compose_file_documents_the_variables_of_the_issue() -> None:
    names = set(documented_variables())
    expected = {
        "FUSION_RUN",
        "FUSION_IMAGE",
        "FUSION_CERTS_DIR",
        "FUSION_ROUTER_BIND",
        "FUSION_ROUTER_PORT",
        "FUSION_PRESET",
        "FUSION_TENSORBOARD_PORT",
        "FUSION_ROBOT_WEIGHTS",
        "FUSION_ROBOT_CORNER1_LOSS",
    }
    assert expected <= names, expected - names


def test_monitor_and_train_run_with_every_compose_variable_exported(router_endpoint: str) -> None:
    env = {**child_env(), **documented_variables()}
    monitor = subprocess.run(
        fusion_argv(
            "monitor", "--once", "--json", "--timeout-s", "1", "--connect", router_endpoint
        ),
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    assert monitor.returncode == 0, monitor.stderr
    assert isinstance(json.loads(monitor.stdout), dict)
    train = subprocess.run(
        fusion_argv("train", "--help"),
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    assert train.returncode == 0, train.stderr
    assert "--wall-limit-s" in train.stdout and "error" not in train.stderr


def test_the_preset_variable_is_still_read(monkeypatch: pytest.MonkeyPatch) -> None:
    from fusionrl.core.config import load_settings
    from fusionrl.core.config.presets import PRESETS

    for name, value in documented_variables().items():
        monkeypatch.setenv(name, value)
    settings = load_settings()
    assert settings.learner.total_updates == PRESETS["quality"]["learner"]["total_updates"]
