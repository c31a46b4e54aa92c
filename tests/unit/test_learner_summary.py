"""The learner's summary.json (fusionrl/learner/cli.py:learner_summary, the schema
of fusionrl/core/summary.py): what a compose learner leaves
in its volume when it stops, with every credential of the settings redacted."""

from __future__ import annotations

import json
from pathlib import Path

from fusionrl.core.config import load_settings, redact_secrets
from fusionrl.learner.cli import learner_summary


def test_redact_secrets_replaces_every_credential_that_is_set() -> None:
    doc = {
        "zenoh": {"user": "learner", "password": "pw-123456789", "tls_private_key": None},
        "list": [{"token": "t"}],
        "lr": 0.1,
    }
    assert redact_secrets(doc) == {
        "zenoh": {"user": "learner", "password": "<redacted>", "tls_private_key": None},
        "list": [{"token": "<redacted>"}],
        "lr": 0.1,
    }


def test_summary_of_a_finished_budget(tmp_path: Path) -> None:
    settings = load_settings(
        preset="local",
        overrides={
            "zenoh": {"password": "secret-pw-123456", "user": "learner"},
            "learner": {"total_updates": 500},
        },
    )
    (tmp_path / "policy.safetensors").write_bytes(b"x")
    record = {"learner/learner_steps": 500, "learner/done": True, "learner/weights_version": 5}
    summary = learner_summary(tmp_path / "summary.json", settings, record)
    text = (tmp_path / "summary.json").read_text()
    assert json.loads(text) == summary
    assert summary["ended_by"] == "budget" and summary["learner_steps"] == 500
    assert summary["policy"] == str(tmp_path / "policy.safetensors")
    assert summary["architecture"] == "late-acc"
    assert summary["versions"]["torch"].startswith("2.13")
    assert summary["settings"]["learner"]["total_updates"] == 500
    assert summary["settings"]["zenoh"]["password"] == "<redacted>"
    assert "secret-pw-123456" not in text


def test_summary_of_a_stopped_run_without_weights(tmp_path: Path) -> None:
    record = {"learner/learner_steps": 12, "learner/done": False}
    summary = learner_summary(tmp_path / "summary.json", load_settings(), record)
    assert summary["ended_by"] == "signal" and summary["policy"] is None
