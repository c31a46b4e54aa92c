"""One run seed, every role's seed: fusionrl.core.config.seeds, `--seed` of train and refine, and
the provenance a run summary records."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from fusionrl.app.cli import app
from fusionrl.core.config import load_settings
from fusionrl.core.config.seeds import SEEDED_ROLES, role_seeds, seed_overrides, settings_seeds


def test_role_seeds_are_fixed_distinct_and_never_collide_across_run_seeds() -> None:
    assert role_seeds(3) == role_seeds(3)
    assert set(role_seeds(3)) == set(SEEDED_ROLES)
    # actor i of a run seeds its arenas and exploration with base + i: with up to 64 actors,
    # no two (run seed, actor) pairs of the first 200 run seeds share a stream, and no role
    # of one run seed reuses another's seed
    actor_streams = [role_seeds(n)["actor"] + i for n in range(200) for i in range(64)]
    assert len(set(actor_streams)) == len(actor_streams)
    every = [v for n in range(200) for v in role_seeds(n).values()]
    assert len(set(every)) == len(every)
    assert all(0 <= v < 2**31 for v in every)
    with pytest.raises(ValueError, match="seed"):
        role_seeds(-1)


def test_seed_overrides_set_every_role_and_none_leaves_the_settings_alone() -> None:
    assert seed_overrides(None) == {}
    settings = load_settings(None, seed_overrides(5), preset="local")
    assert settings_seeds(settings) == role_seeds(5)
    plain = load_settings(None, preset="local")
    assert settings_seeds(plain) == {"actor": 0, "learner": 0, "replay": 0, "evaluator": 7}


def test_fusion_train_seed_reaches_every_role(tmp_path: Path, monkeypatch) -> None:
    from fusionrl.app import cluster_cli

    seen = {}

    def fake_train(settings, *, run_dir, seed=None):
        seen.update(settings=settings, seed=seed)
        return 0

    monkeypatch.setattr(cluster_cli, "_train_with_progress", fake_train)
    res = CliRunner().invoke(app, ["train", "--seed", "2", "--runs-dir", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert seen["seed"] == 2 and settings_seeds(seen["settings"]) == role_seeds(2)
    bad = CliRunner().invoke(app, ["train", "--seed", "-1", "--runs-dir", str(tmp_path)])
    assert bad.exit_code == 2 and "--seed" in bad.output


def test_provenance_records_seed_commit_versions_and_redacted_settings() -> None:
    from fusionrl.core.provenance import provenance

    settings = load_settings(
        None, {**seed_overrides(1), "zenoh": {"user": "u", "password": "hunter2"}}, preset="local"
    )
    doc = provenance(settings, seed=1)
    assert doc["seed"] == 1 and doc["seeds"] == role_seeds(1)
    assert doc["settings"]["learner"]["seed"] == role_seeds(1)["learner"]
    assert doc["settings"]["zenoh"]["password"] == "<redacted>"
    assert "hunter2" not in str(doc)
    assert len(doc["git"]["commit"]) == 40 and isinstance(doc["git"]["dirty"], bool)
    assert doc["versions"]["numpy"] and doc["versions"]["torch"]
