"""What can be evaluated, as one function ``fn(scans, present) -> actions``: a weights file,
loaded weights, a torch module (acted on under an action rule), a plain function, or the
reference policies ``random`` and ``scripted``. torch is imported only for a network.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fusionrl.core.spec import NUM_ACTIONS
from fusionrl.evaluation.errors import EvalError

if TYPE_CHECKING:  # torch stays out of import time
    import torch

__all__ = ["PolicyFn", "resolve_policy"]

# A policy is a weights path, a LoadedWeights, a torch module, "random", "scripted", or a plain
# function (scans (B,3,128) float32, present (B,3) bool) -> actions (B,) int.
PolicyFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def resolve_policy(
    policy: Any, *, device: str = "cpu", seed: int = 0, rule: str = "greedy"
) -> tuple[PolicyFn, dict[str, Any]]:
    """Turn what the caller gave into ``fn(scans, present) -> actions`` plus metadata; a
    network acts under the action ``rule`` (``fusionrl.core.action_rule.choose``), anything else
    only as itself."""
    from fusionrl.core.action_rule import check_rule

    try:
        check_rule(rule)
    except ValueError as exc:
        raise EvalError(str(exc)) from None
    fn, meta = _resolve(policy, device=device, seed=seed, rule=rule)
    if rule != "greedy" and meta["policy_kind"] != "greedy":
        raise EvalError(
            f"action rule {rule!r} applies to a network's Q-values, not to "
            f"the {meta['policy_kind']} policy"
        )
    if meta["policy_kind"] == "greedy":
        meta = {**meta, "action_rule": rule}
    return fn, meta


def _resolve(policy: Any, *, device: str, seed: int, rule: str) -> tuple[PolicyFn, dict[str, Any]]:
    if isinstance(policy, str) and policy == "scripted":
        return _no_observation_policy, {"policy_kind": "scripted", "architecture": None}
    if isinstance(policy, str) and policy == "random":
        rng = np.random.default_rng(seed)

        def uniform(scans: np.ndarray, present: np.ndarray) -> np.ndarray:
            return rng.integers(0, NUM_ACTIONS, size=len(scans))

        return uniform, {"policy_kind": "random", "architecture": None}
    if isinstance(policy, str | Path):
        path = Path(policy)
        if not path.exists():
            raise EvalError(f"weights file {path} does not exist")
        from fusionrl.models import weights

        try:
            loaded = weights.load(path)
        except (
            ValueError
        ) as exc:  # fusionrl.models.weights.WeightsError: not a weights file we can use
            raise EvalError(f"weights file {path}: {exc}") from exc
        fn, meta = _resolve(loaded, device=device, seed=seed, rule=rule)
        return fn, {**meta, "weights": str(path)}
    import torch

    if isinstance(policy, torch.nn.Module):
        return _greedy(policy, device, rule), {"policy_kind": "greedy", "architecture": None}
    if hasattr(policy, "state_dict") and hasattr(policy, "architecture"):  # LoadedWeights
        from fusionrl.models import weights

        net = weights.build(policy)
        meta = {
            "policy_kind": "greedy",
            "architecture": policy.architecture,
            "weights_version": int(policy.version),
            "learner_step": int(policy.learner_step),
        }
        return _greedy(net, device, rule), meta
    if callable(policy):
        return policy, {"policy_kind": "function", "architecture": None}
    raise EvalError(
        f"policy {policy!r}: expected a weights path, LoadedWeights, torch module, function "
        "or 'random'"
    )


def _no_observation_policy(scans: np.ndarray, present: np.ndarray) -> np.ndarray:
    raise EvalError("the scripted controller acts from the true poses, not from observations")


def _greedy(net: torch.nn.Module, device: str, rule: str) -> PolicyFn:
    from fusionrl.models.policy import greedy

    return greedy(net, device=device, rule=rule)
