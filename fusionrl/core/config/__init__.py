"""Configuration: one frozen pydantic model per role, composed into :class:`Settings`.

Sources, lowest to highest precedence: the defaults here, a TOML file (``--config``), environment
variables (``FUSION_LEARNER__BATCH_SIZE=64``), CLI options. A bad value fails at start with
:class:`ConfigError`, whose message names the field (``learner.batch_size``).
"""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from fusionrl.core.config.actor import ActorConfig
from fusionrl.core.config.arena import ArenaConfig
from fusionrl.core.config.cluster import ClusterConfig
from fusionrl.core.config.evaluator import EvaluatorConfig
from fusionrl.core.config.learner import ARCHITECTURES, LearnerConfig
from fusionrl.core.config.presets import PRESETS
from fusionrl.core.config.replay import ReplayConfig
from fusionrl.core.config.zenoh import ZenohConfig

__all__ = [
    "ARCHITECTURES",
    "ActorConfig",
    "ArenaConfig",
    "ClusterConfig",
    "ConfigError",
    "EvaluatorConfig",
    "LearnerConfig",
    "ReplayConfig",
    "Settings",
    "ZenohConfig",
    "PRESET_ENV",
    "load_settings",
    "parse_setting_value",
    "redact_secrets",
]


class ConfigError(ValueError):
    """An invalid configuration value; the message names each bad field."""


class Settings(BaseModel):
    """Everything a process may need; each role reads its own part."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    zenoh: ZenohConfig = Field(default_factory=ZenohConfig)
    arena: ArenaConfig = Field(default_factory=ArenaConfig)
    actor: ActorConfig = Field(default_factory=ActorConfig)
    replay: ReplayConfig = Field(default_factory=ReplayConfig)
    learner: LearnerConfig = Field(default_factory=LearnerConfig)
    cluster: ClusterConfig = Field(default_factory=ClusterConfig)
    evaluator: EvaluatorConfig = Field(default_factory=EvaluatorConfig)
    # The robot side's section stays raw here: its model, fusionrl.robot.config.RobotConfig, belongs
    # to the robot role, which the core does not import; every robot command validates it at start
    # (fusionrl.robot.config.build_config), with its options over it.
    robot: dict[str, Any] = Field(
        default_factory=dict,
        description="[robot]: the robot side's settings "
        "(fusionrl.robot.config.RobotConfig: tick_s, "
        "wait_s, max_age_s, lockstep, seed, ..., links.<corner>.<field>), under fusion robot's "
        "options.",
    )


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def load_settings(
    config_file: str | Path | None = None,
    overrides: dict[str, dict[str, Any]] | None = None,
    *,
    preset: str | None = None,
) -> Settings:
    """Build :class:`Settings` from defaults < preset < TOML < env < ``overrides`` (CLI)."""
    file_values: dict[str, Any] = {}
    if preset is None:
        preset = os.environ.get(PRESET_ENV) or None
    if preset is not None:
        if preset not in PRESETS:
            raise ConfigError(
                f"preset: unknown preset {preset!r}; known: {', '.join(PRESETS)}"
                + (f" (from {PRESET_ENV})" if os.environ.get(PRESET_ENV) == preset else "")
            )
        file_values = _deep_merge(file_values, PRESETS[preset])
    if config_file is not None:
        path = Path(config_file)
        try:
            file_values = _deep_merge(file_values, tomllib.loads(path.read_text()))
        except FileNotFoundError as exc:
            raise ConfigError(f"config: file {path} does not exist") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config: {path} is not valid TOML: {exc}") from exc
    cli = {k: {f: v for f, v in d.items() if v is not None} for k, d in (overrides or {}).items()}
    try:
        return Settings(**_deep_merge(_merge_env_over(file_values), cli))
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc)) from exc


# ``FUSION_PRESET=local`` picks a preset where a command has no --preset (compose passes it to
# every role, so that all of them run one recipe).
PRESET_ENV = "FUSION_PRESET"


def _merge_env_over(file_values: dict[str, Any]) -> dict[str, Any]:
    """File values with every ``FUSION_<SECTION>__<FIELD>`` variable laid over them.

    The rule: a name with a double underscore is a setting, and must name a section and a
    field; a name without one is not a setting and is left alone (compose's own variables such
    as FUSION_RUN or FUSION_IMAGE, FUSION_PRESET, FUSION_ROBOT_WEIGHTS) unless it is a section's
    name and one of its fields joined by one underscore, the likely typo of a setting
    (FUSION_LEARNER_BATCH_SIZE), which fails naming the variable.
    """
    merged = dict(file_values)
    prefix = "FUSION_"
    for name, raw in os.environ.items():
        if not name.startswith(prefix):
            continue
        path = name[len(prefix) :].lower().split("__")
        if len(path) == 1:
            if _is_setting_typo(path[0]):
                raise ConfigError(
                    f"{name}: a setting is FUSION_<SECTION>__<FIELD> with two underscores, "
                    "e.g. FUSION_LEARNER__BATCH_SIZE"
                )
            continue
        if len(path) != 2 or not all(path):
            raise ConfigError(
                f"{name}: expected FUSION_<SECTION>__<FIELD>, e.g. FUSION_LEARNER__BATCH_SIZE"
            )
        section, fld = path
        merged.setdefault(section, {})
        if isinstance(merged[section], dict):
            merged[section] = {**merged[section], fld: parse_setting_value(raw)}
    return merged


def _is_setting_typo(name: str) -> bool:
    """``learner_batch_size``: a section and one of its fields joined by one underscore."""
    for section, info in Settings.model_fields.items():
        model = info.annotation
        fld = name.removeprefix(f"{section}_")
        is_model = isinstance(model, type) and issubclass(model, BaseModel)
        if fld != name and is_model and fld in model.model_fields:  # type: ignore[union-attr]
            return True
    return False


def parse_setting_value(raw: str) -> Any:
    """A setting's value from text (an environment variable, ``--set``): JSON where it parses
    (numbers, booleans, lists), else the plain string."""
    try:
        return json.loads(raw)
    except ValueError:
        return raw


_SECRET_FIELDS = ("password", "secret", "private_key", "token")


def redact_secrets(doc: Any) -> Any:
    """``doc`` (a settings dump) with the value of every credential field replaced by
    ``"<redacted>"`` where one is set: for records that leave the process (summaries, logs)."""
    if isinstance(doc, dict):
        return {
            k: (
                "<redacted>"
                if v is not None and any(s in k for s in _SECRET_FIELDS)
                else redact_secrets(v)
            )
            for k, v in doc.items()
        }
    if isinstance(doc, list):
        return [redact_secrets(v) for v in doc]
    return doc


def format_validation_error(exc: ValidationError) -> str:
    lines = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "settings"
        shown = err.get("input")
        if any(s in loc for s in _SECRET_FIELDS) or isinstance(shown, dict):
            # Never echo a credential, nor a whole section that may hold one.
            lines.append(f"{loc}: {err['msg']}")
        else:
            lines.append(f"{loc}: {err['msg']} (got {shown!r})")
    return "invalid configuration:\n  " + "\n  ".join(lines)
