"""The layering rule, read from every module's imports (docs/architecture.md, "Layers").

The sub-packages of :mod:`fusionrl` are layers, lowest first:

0. ``core``: imports nothing of ours;
1. ``arena`` (the simulator) and ``models`` (the networks): the core only, not each other;
2. ``evaluation`` (starts, policies, roll-outs, scores): the layers below;
3. the roles ``replay``, ``actors``, ``learner``, ``robot``: the layers below, and of another
   role only its public client surface (:data:`PUBLIC`);
4. ``app``, the application: anything; nothing imports it.

Every import counts, also those inside functions: a lazy import crosses the layer all the same.
And no two modules import each other, directly or round a circle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from fusionrl.core.seams import (
    BatchSource,
    ExperienceSink,
    PrioritySink,
    StatsSink,
    WeightsSink,
    WeightsSource,
)

REPO = Path(__file__).resolve().parents[2]
ROOT = "fusionrl"
LAYERS: dict[str, int] = {
    "core": 0,
    "arena": 1,
    "models": 1,
    "evaluation": 2,
    "replay": 3,
    "actors": 3,
    "learner": 3,
    "robot": 3,
    "app": 4,
}
ROLES = {name for name, rank in LAYERS.items() if rank == 3}
# What one role may import of another: its client surface, nothing else.
PUBLIC = {
    "fusionrl.replay.client",  # actors insert, the learner samples
}


def _modules(repo: Path) -> dict[str, Path]:
    out = {}
    for path in sorted((repo / ROOT).rglob("*.py")):
        parts = list(path.relative_to(repo).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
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
            # `from fusionrl.models import weights` imports the module, not the package's names
            subs = [f"{name}.{a.name}" for a in node.names if _is_module(repo, f"{name}.{a.name}")]
            found.update(subs or [name])
    return {name for name in found if name == ROOT or name.startswith(ROOT + ".")}


def _is_module(repo: Path, name: str) -> bool:
    path = repo.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _layer(name: str) -> str | None:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else None


def violations(repo: Path | None = None) -> list[str]:
    repo = repo or REPO
    bad = []
    for module, path in _modules(repo).items():
        layer = _layer(module)
        rel = path.relative_to(repo)
        if layer is None or module == f"{ROOT}.__main__":
            continue  # fusionrl/__init__.py and __main__.py: the entry points
        if layer not in LAYERS:
            bad.append(f"{rel}: in no layer (add {layer!r} to LAYERS)")
            continue
        for name in sorted(_imports(module, path, repo)):
            target = _layer(name)
            if target == layer:
                continue
            if target is None or target not in LAYERS:
                bad.append(f"{rel}: imports {name} (not a layer)")
            elif target == "app":
                bad.append(f"{rel}: imports {name} (nothing imports the application)")
            elif LAYERS[target] > LAYERS[layer]:
                bad.append(f"{rel}: imports {name} (an upward import, {layer} -> {target})")
            elif LAYERS[target] == LAYERS[layer] and not (layer in ROLES and name in PUBLIC):
                bad.append(f"{rel}: imports {name} (a sibling's internals, {layer} -> {target})")
    return bad


def circles(repo: Path | None = None) -> list[list[str]]:
    """The import circles between modules (Tarjan's strongly connected components of size > 1,
    or a module importing itself). A package importing its own sub-module to re-export it is no
    circle unless the sub-module imports the package's names back."""
    repo = repo or REPO
    modules = _modules(repo)
    graph = {
        m: {n for n in _imports(m, p, repo) if n in modules and n != m} for m, p in modules.items()
    }
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_every_module_keeps_to_its_layer() -> None:
    assert violations() == []


def test_no_import_circles() -> None:
    assert circles() == []


def _fake(tmp_path: Path) -> Path:
    fake = tmp_path / "repo"
    for layer in LAYERS:
        (fake / ROOT / layer).mkdir(parents=True)
        (fake / ROOT / layer / "__init__.py").write_text("")
    (fake / ROOT / "__init__.py").write_text("")
    return fake


def test_the_rule_catches_a_crossing(tmp_path) -> None:
    """The checker itself: an upward import, a lazy one, a sibling's internals, the application
    imported, and a role's public client (allowed)."""
    fake = _fake(tmp_path)
    (fake / ROOT / "core" / "bad.py").write_text("def f():\n    from fusionrl import arena\n")
    (fake / ROOT / "arena" / "up.py").write_text("from fusionrl.evaluation import starts\n")
    (fake / ROOT / "evaluation" / "starts.py").write_text("")
    (fake / ROOT / "arena" / "side.py").write_text("import fusionrl.models.networks\n")
    (fake / ROOT / "models" / "networks.py").write_text("")
    (fake / ROOT / "learner" / "worse.py").write_text("from fusionrl.replay.storage import S\n")
    (fake / ROOT / "actors" / "fine.py").write_text("from fusionrl.replay.client import Inserter\n")
    (fake / ROOT / "replay" / "app_user.py").write_text("import fusionrl.app.cli\n")
    (fake / ROOT / "replay" / "client.py").write_text("")
    (fake / ROOT / "replay" / "storage.py").write_text("")
    (fake / ROOT / "app" / "cli.py").write_text("from fusionrl.replay import storage\n")
    found = violations(fake)
    assert any("core/bad.py" in v and "fusionrl.arena" in v for v in found)
    assert any("arena/up.py" in v and "upward" in v for v in found)
    assert any("arena/side.py" in v and "sibling" in v for v in found)
    assert any("learner/worse.py" in v and "replay.storage" in v for v in found)
    assert any("replay/app_user.py" in v and "app.cli" in v for v in found)
    assert not any("actors/fine.py" in v for v in found)
    assert not any("app/cli.py" in v for v in found)


def test_the_rule_catches_a_circle(tmp_path) -> None:
    fake = _fake(tmp_path)
    (fake / ROOT / "arena" / "a.py").write_text("from fusionrl.arena import b\n")
    (fake / ROOT / "arena" / "b.py").write_text("def f():\n    from fusionrl.arena.c import x\n")
    (fake / ROOT / "arena" / "c.py").write_text("import fusionrl.arena.a\n")
    (fake / ROOT / "arena" / "d.py").write_text("import fusionrl.arena.a\n")
    assert circles(fake) == [["fusionrl.arena.a", "fusionrl.arena.b", "fusionrl.arena.c"]]


@pytest.mark.parametrize(
    ("protocol", "implementation"),
    [
        (ExperienceSink, "fusionrl.replay.client.Inserter"),
        (BatchSource, "fusionrl.replay.client.BatchFetcher"),
        (WeightsSink, "fusionrl.learner.learner.WeightsPublisher"),
        (WeightsSource, "fusionrl.actors.weights_client.WeightsClient"),
        (PrioritySink, "fusionrl.replay.client.PrioritySender"),
        (StatsSink, "fusionrl.core.stats.Announcer"),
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
