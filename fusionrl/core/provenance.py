"""Where a run came from: the package's version, the git commit of the checkout the code runs
from (and whether it had changes), the versions of the packages that change what a run
computes, and the resolved settings: flattened for TensorBoard's hparams (:func:`hparams`, the
learner's TensorBoard run) and as the provenance fields of every ``summary.json``
(:func:`provenance`, :mod:`fusionrl.core.summary`). A result in ``results/`` can then be traced
to the code and the configuration that produced it.
"""

from __future__ import annotations

import importlib.metadata
import json
import subprocess
from pathlib import Path
from typing import Any

from fusionrl.core.config import Settings, redact_secrets
from fusionrl.core.config.seeds import settings_seeds

__all__ = ["PACKAGES", "git_state", "hparams", "package_versions", "provenance"]

# The distributions whose versions change what a run computes.
PACKAGES = ("fusionrl", "torch", "numpy", "pybullet", "eclipse-zenoh", "pydantic")
_REPO = Path(__file__).resolve().parents[2]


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


def hparams(settings: Settings) -> dict[str, str | int | float | bool]:
    """One flat dict for TensorBoard's hparams: ``version``, ``git.commit``, ``git.dirty``,
    ``versions.<package>`` and every setting as ``<section>.<field>`` (credentials redacted;
    what TensorBoard cannot show, None and lists, as JSON text)."""
    doc = {
        "version": package_versions()["fusionrl"],
        "git": git_state(),
        "versions": package_versions(),
        **redact_secrets(settings.model_dump(mode="json")),
    }
    out: dict[str, str | int | float | bool] = {}

    def flatten(prefix: str, value: Any) -> None:
        if isinstance(value, dict) and value:
            for k, v in value.items():
                flatten(f"{prefix}.{k}" if prefix else str(k), v)
        elif isinstance(value, bool | int | float | str):
            out[prefix] = value
        else:
            out[prefix] = json.dumps(value)

    flatten("", doc)
    return out


def provenance(settings: Settings, *, seed: int | None) -> dict[str, Any]:
    """A run summary's provenance fields: ``seed`` (the run seed of ``--seed``, None when the
    settings' own seeds ran), ``seeds`` (each role's, as resolved), ``git``, ``versions`` and
    ``settings`` (every field, credentials redacted)."""
    return {
        "seed": seed,
        "seeds": settings_seeds(settings),
        "git": git_state(),
        "versions": package_versions(),
        "settings": redact_secrets(settings.model_dump(mode="json")),
    }
