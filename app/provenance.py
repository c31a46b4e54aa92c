"""What a run summary records about where it came from: the run seed and every role's seed,
the git commit (and whether the tree had changes), the package versions and the resolved
settings with every credential redacted. A result in ``results/`` can then be traced to the
code and the configuration that produced it.
"""

from __future__ import annotations

import importlib.metadata
import subprocess
from pathlib import Path
from typing import Any

from fusion.config import Settings, redact_secrets
from fusion.config.seeds import settings_seeds

__all__ = ["PACKAGES", "git_state", "package_versions", "provenance"]

# The distributions whose versions change what a run computes.
PACKAGES = ("fusionrl", "torch", "numpy", "pybullet", "eclipse-zenoh", "pydantic")
_REPO = Path(__file__).resolve().parents[1]


def package_versions() -> dict[str, str | None]:
    """Installed version of each of :data:`PACKAGES` (None: not installed)."""
    out: dict[str, str | None] = {}
    for dist in PACKAGES:
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = None
    return out


def git_state(repo: Path = _REPO) -> dict[str, Any]:
    """``{"commit": sha, "dirty": bool}`` of the checkout the code runs from; both None where
    it is not a git checkout (an installed wheel) or git is missing."""

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(
                ["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=10
            )
        except (OSError, subprocess.TimeoutExpired):
            return None
        return done.stdout if done.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    if commit is None:
        return {"commit": None, "dirty": None}
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit.strip(), "dirty": None if status is None else bool(status.strip())}


def provenance(settings: Settings, *, seed: int | None) -> dict[str, Any]:
    """The summary's provenance fields: ``seed`` (the run seed of ``--seed``, None when the
    settings' own seeds ran), ``seeds`` (each role's, as resolved), ``git``, ``versions`` and
    ``settings`` (every field, credentials redacted)."""
    return {
        "seed": seed,
        "seeds": settings_seeds(settings),
        "git": git_state(),
        "versions": package_versions(),
        "settings": redact_secrets(settings.model_dump(mode="json")),
    }
