"""The algorithm is written once: each part of the actor's and the learner's step is called
from one place only, the step (``fusionrl/actors/acting.py``, ``fusionrl/learner/step.py``), which
every loop, the probe and the benches share. A second acting or update loop fails here by name."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("fusionrl", "scripts")

# callee -> the one file that may call it
ONE_CALLER = {
    "NStepReturns": "fusionrl/actors/acting.py",
    "SensorHiding": "fusionrl/actors/acting.py",
    "assemble_transitions": "fusionrl/actors/acting.py",
    "epsilon_greedy": "fusionrl/actors/acting.py",
    "from_config": "fusionrl/actors/acting.py",  # Guide.from_config (PrioritizedSampler's is below)
    "dqn_update": "fusionrl/learner/step.py",
    "refine_update": "fusionrl/learner/step.py",
    "soft_update": "fusionrl/learner/step.py",
    "hard_update": "fusionrl/learner/step.py",
    "learning_rate": "fusionrl/learner/step.py",
}


@functools.cache
def _calls() -> dict[str, set[str]]:
    found: dict[str, set[str]] = {}
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            tree = ast.parse(path.read_text(), filename=str(path))
            for node in ast.walk(tree):
                if not isinstance(node, ast.Call):
                    continue
                func = node.func
                name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
                owner = func.value if isinstance(func, ast.Attribute) else None
                if name == "from_config" and not (
                    isinstance(owner, ast.Name) and owner.id == "Guide"
                ):
                    continue
                if name in ONE_CALLER:
                    found.setdefault(name, set()).add(str(path.relative_to(REPO)))
    return found


@pytest.mark.parametrize("callee", sorted(ONE_CALLER))
def test_each_part_of_a_step_has_one_caller(callee: str) -> None:
    assert _calls().get(callee) == {ONE_CALLER[callee]}


def test_the_loops_the_probe_and_the_benches_take_the_steps() -> None:
    users = {
        "ActorStep": {"fusionrl/actors/actor.py", "fusionrl/app/probe.py"},
        "Learner": {
            "fusionrl/learner/learner.py",
            "fusionrl/learner/bench.py",
            "fusionrl/app/probe.py",
        },
    }
    for name, files in users.items():
        for file in files:
            tree = ast.parse((REPO / file).read_text())
            called = {
                n.func.id
                for n in ast.walk(tree)
                if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)
            }
            assert name in called, f"{file} does not build a {name}"
    probe = (REPO / "fusionrl/app/probe.py").read_text()
    assert "act_and_store" not in probe and "_probe_update" not in probe
