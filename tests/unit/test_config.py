"""Config precedence (defaults < preset < TOML < env < CLI); errors name the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from fusionrl.core.config import ConfigError, Settings, load_settings


def test_defaults_are_the_papers_learning_rule() -> None:
    s = load_settings()
    assert (s.learner.batch_size, s.learner.lr, s.replay.capacity) == (32, 1e-4, 1_000_000)
    assert s.learner.architecture == "late-acc"


def test_precedence_toml_then_env_then_cli(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = tmp_path / "run.toml"
    cfg.write_text("[learner]\nbatch_size = 8\nlr = 0.5\ngamma = 0.9\n[zenoh]\nrun = 'fromfile'\n")
    monkeypatch.setenv("FUSION_LEARNER__BATCH_SIZE", "16")
    monkeypatch.setenv("FUSION_LEARNER__LR", "0.25")
    s = load_settings(cfg, {"learner": {"lr": 0.125, "gamma": None}})
    assert s.learner.gamma == 0.9  # file only
    assert s.learner.batch_size == 16  # env beats file
    assert s.learner.lr == 0.125  # CLI beats env
    assert s.zenoh.run == "fromfile"


def test_env_endpoint_list_is_comma_separated(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FUSION_ZENOH__CONNECT", "tcp/10.0.0.1:7447,tcp/10.0.0.2:7447")
    assert load_settings().zenoh.connect == ("tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447")


def test_paper_preset() -> None:
    s = load_settings(preset="paper")
    assert (s.learner.total_updates, s.learner.batch_size, s.replay.capacity) == (
        1_500_000,
        32,
        1_000_000,
    )
    with pytest.raises(ConfigError, match="preset"):
        load_settings(preset="nope")


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"learner": {"batch_size": 0}}, "learner.batch_size"),
        ({"learner": {"architecture": "resnet"}}, "learner.architecture"),
        ({"zenoh": {"connect": ("localhost:7447",)}}, "zenoh.connect"),
        ({"zenoh": {"run": "a/b"}}, "zenoh.run"),
        ({"replay": {"capacity": 10, "min_size_to_sample": 20}}, "min_size_to_sample=20"),
        ({"learner": {"no_such_field": 1}}, "learner.no_such_field"),
    ],
)
def test_bad_values_fail_naming_the_field(overrides: dict, field: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_settings(overrides=overrides)
    assert field in str(info.value)


def test_bad_env_name_and_missing_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_settings(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[learner\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_settings(bad)
    monkeypatch.setenv("FUSION_LEARNER_BATCH_SIZE", "3")  # one underscore: a typo
    with pytest.raises(ConfigError, match="FUSION_LEARNER_BATCH_SIZE.*two underscores"):
        load_settings()
    monkeypatch.delenv("FUSION_LEARNER_BATCH_SIZE")
    monkeypatch.setenv("FUSION_LEARNER__BATCH__SIZE", "3")
    with pytest.raises(ConfigError, match="FUSION_LEARNER__BATCH__SIZE"):
        load_settings()


def test_compose_variables_are_not_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    # docker-compose.yml's own variables (and any FUSION_* without a double underscore that
    # does not begin with a section's name) never stop a command
    for name in ("FUSION_RUN", "FUSION_IMAGE", "FUSION_CERTS_DIR", "FUSION_ROUTER_PORT"):
        monkeypatch.setenv(name, "exp1")
    assert load_settings() == Settings()
    assert load_settings().zenoh.run == "default"


def test_preset_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FUSION_PRESET", "local")
    assert load_settings() == load_settings(preset="local")
    assert load_settings(preset="paper").learner.total_updates == 1_500_000  # the flag wins
    monkeypatch.setenv("FUSION_PRESET", "fast")
    with pytest.raises(ConfigError, match="'fast'.*FUSION_PRESET"):
        load_settings()


RECIPES = sorted((Path(__file__).parents[2] / "docs" / "learning" / "recipes").glob("*.toml"))


@pytest.mark.parametrize("recipe", RECIPES, ids=lambda p: p.stem)
def test_every_recipe_of_docs_learning_loads_over_the_local_preset_as_written(recipe: Path) -> None:
    import tomllib

    tables = tomllib.loads(recipe.read_text())
    s = load_settings(recipe, preset="local")
    for section, fields in tables.items():
        for name, value in fields.items():  # each setting arrives as the file says
            assert getattr(getattr(s, section), name) == value, f"{recipe.name}: {section}.{name}"


def test_the_recipes_are_found() -> None:
    assert len(RECIPES) >= 10 and any(p.stem == "advantage0.9" for p in RECIPES)


def test_the_fusion_preset_is_local_with_the_screened_previous_action_recipe() -> None:
    # docs/learning.md screens the recipe file over --preset local; the preset must train it
    recipe = Path(__file__).parents[2] / "docs/learning/recipes/bearing10k-swap-aux-w10-prev.toml"
    screened = load_settings(recipe, {}, preset="local")
    fusion = load_settings(None, {}, preset="fusion")
    assert fusion.learner == screened.learner
    assert (fusion.actor, fusion.replay, fusion.evaluator) == (
        screened.actor,
        screened.replay,
        screened.evaluator,
    )
    assert fusion.cluster.wall_limit_s is not None and fusion.cluster.wall_limit_s >= 1_200
