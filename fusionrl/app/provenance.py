"""What a run summary records about where it came from: the run seed and every role's seed,
the git commit (and whether the tree had changes), the package versions and the resolved
settings with every credential redacted. A result in ``results/`` can then be traced to the
code and the configuration that produced it. The commit and the versions come from
:mod:`fusionrl.core.provenance`, which the learner's TensorBoard hparams use too.
"""

from __future__ import annotations

from typing import Any

from fusionrl.core.config import Settings, redact_secrets
from fusionrl.core.config.seeds import settings_seeds
from fusionrl.core.provenance import PACKAGES, git_state, package_versions

__all__ = ["PACKAGES", "git_state", "package_versions", "provenance"]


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
