"""The base of every role's configuration model."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class RoleConfig(BaseModel):
    """Frozen, strict about unknown fields: a typo in a TOML file or env var fails at start."""

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)
