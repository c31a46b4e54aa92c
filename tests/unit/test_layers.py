"""The layering rule, read from every module's imports (docs/architecture.md, "Layers").

- the core (``fusion``) imports no role and not the application;
- a role (``actors``, ``learner``, ``replay``, ``models``, ``robot``) imports the core, itself,
  and of another role only its public client surface (:data:`PUBLIC`); never the application;
- nothing imports the application (``app``) but the application itself (and the tests).

Every import counts, also those inside functions: a lazy import crosses the layer all the same.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from fusion.seams import (
    BatchSource,
    ExperienceSink,
    PrioritySink,
    StatsSink,
    WeightsSink,
    WeightsSource,
)

REPO = Path(__file__).resolve().parents[2]
CORE = "fusion"
ROLES = ("actors", "learner", "replay", "models", "robot")
APP = "app"
# What one role may import of another: its client surface, nothing else.
PUBLIC = {
    "replay.client",  # actors insert, the learner samples
    "models",  # the package's lazy public names (networks, DropPath)
    "models.weights",  # weights files and messages
    "models.policy",  # a network as a policy
    "models.export",  # a network as ONNX (the robot side's bench exports one)
    "actors.arena",  # the simulator, behind the robot side's plant (robot.plant)
    "actors.evaluation",  # the shipped start configurations and the summary of fusion eval
}


def _modules(repo: Path) -> list[tuple[str, Path]]:
    out = []
    for top in (CORE, *ROLES, APP):
        for path in sorted((repo / top).rglob("*.py")):
            rel = path.relative_to(repo).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out.append((".".join(parts), path))
    return out


def _imports(module: str, path: Path, repo: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                name = ".".join([*base, node.module] if node.module else base)
            else:
                name = node.module or ""
            # `from models import weights` imports the module models.weights, not models' names
            subs = [f"{name}.{a.name}" for a in node.names if _is_module(repo, f"{name}.{a.name}")]
            found.update(subs or [name])
    return found


def _is_module(repo: Path, name: str) -> bool:
    path = repo.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _top(name: str) -> str:
    return name.split(".", 1)[0]


def violations(repo: Path | None = None) -> list[str]:
    repo = repo or REPO
    ours = {CORE, *ROLES, APP}
    bad = []
    for module, path in _modules(repo):
        layer = _top(module)
        for name in sorted(_imports(module, path, repo)):
            target = _top(name)
            if target not in ours or target == layer:
                continue
            rel = path.relative_to(repo)
            if target == APP:
                bad.append(f"{rel}: imports {name} (nothing imports the application)")
            elif layer == CORE:
                bad.append(f"{rel}: imports {name} (the core imports no role)")
            elif layer in ROLES and target in ROLES and name not in PUBLIC:
                bad.append(f"{rel}: imports {name} (another role's internals)")
    return bad


def test_every_module_keeps_to_its_layer() -> None:
    assert violations() == []


def test_the_rule_catches_a_crossing(tmp_path) -> None:
    """The checker itself: a core module that imports a role, and a role that imports another
    role's internals, are both reported."""
    fake = tmp_path / "repo"
    for top in (CORE, *ROLES, APP):
        (fake / top).mkdir(parents=True)
        (fake / top / "__init__.py").write_text("")
    (fake / CORE / "bad.py").write_text("def f():\n    from actors import evaluation\n")
    (fake / "learner" / "worse.py").write_text("from replay.storage import Storage\n")
    (fake / "actors" / "fine.py").write_text("from replay.client import Inserter\n")
    (fake / "replay" / "app_user.py").write_text("import app.cli\n")
    (fake / "replay" / "client.py").write_text("")
    (fake / "replay" / "storage.py").write_text("")
    (fake / "actors" / "evaluation.py").write_text("")
    found = violations(fake)
    assert any("fusion/bad.py" in v and "actors.evaluation" in v for v in found)
    assert any("learner/worse.py" in v and "replay.storage" in v for v in found)
    assert any("replay/app_user.py" in v and "app.cli" in v for v in found)
    assert not any("actors/fine.py" in v for v in found)


@pytest.mark.parametrize(
    ("protocol", "implementation"),
    [
        (ExperienceSink, "replay.client.Inserter"),
        (BatchSource, "replay.client.BatchFetcher"),
        (WeightsSink, "learner.learner.WeightsPublisher"),
        (WeightsSource, "actors.weights_client.WeightsClient"),
        (PrioritySink, "replay.client.PrioritySender"),
        (StatsSink, "fusion.stats.Announcer"),
    ],
)
def test_the_seams_are_what_the_roles_implement(protocol, implementation) -> None:
    import importlib
    import inspect

    module, _, name = implementation.rpartition(".")
    cls = getattr(importlib.import_module(module), name)
    for member in protocol.__dict__:
        if member.startswith("_") or not callable(getattr(protocol, member)):
            continue
        assert hasattr(cls, member), f"{implementation} lacks {member}"
        want = list(inspect.signature(getattr(protocol, member)).parameters)
        have = list(inspect.signature(getattr(cls, member)).parameters)
        assert have[: len(want)] == want, (implementation, member, have, want)
