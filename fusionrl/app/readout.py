"""Does a network's fused representation know where the can is? A linear read-out of "is the
can to the robot's left?" from fc1's features (after its ReLU), on random starts where only
the corner lidars can see the can (the *behind* stratum of :mod:`fusionrl.app.report.strata`):
what the robot's own lidar cannot tell, the corners can. With the corner paths removed (their
scans zeroed, marked absent) the same read-out says how much of that comes from the corners.

The read-out is an L2-regularised logistic regression fitted on half of the states and scored
on the other half (held out); the share of the majority side is printed beside it, the floor
a read-out that knows nothing reaches. Beside it, the policy's own answer on the same states:
how often its Q-value for turning towards the can exceeds that for turning away (the scripted
controller always turns towards it), with and without the corners.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import torch

from fusionrl.arena import VectorArena, world
from fusionrl.core.config import ArenaConfig
from fusionrl.core.spec import PREV_NONE
from fusionrl.models import QNetwork, takes_prev_action

__all__ = ["Readout", "behind_states", "side_readout"]


@dataclass(frozen=True)
class Readout:
    """Held-out accuracy of the can's side from the features, with and without the corners."""

    states: int  # behind states, half for fitting and half held out
    accuracy: float  # with every sensor present
    accuracy_without_corners: float  # the corner paths removed
    majority: float  # the held-out half's share of its commoner side
    # the policy's own answer, on every state: the share where its Q-value for turning towards
    # the can (rotate_ccw for a can on the left) exceeds that for turning away
    turns_towards: float = float("nan")
    turns_towards_without_corners: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        return {
            "states": self.states,
            "accuracy": self.accuracy,
            "accuracy_without_corners": self.accuracy_without_corners,
            "majority": self.majority,
            "turns_towards": self.turns_towards,
            "turns_towards_without_corners": self.turns_towards_without_corners,
        }


def behind_states(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` random states whose can only the corner lidars see: (scans (n, 3, 128) metres,
    present (n, 3), can on the left (n,) bool), from starts drawn with the arena's own sampler
    (``seed``; not the shipped evaluation starts)."""
    from fusionrl.app.report.strata import start_strata
    from fusionrl.evaluation import draw_configs

    kept: list[np.ndarray] = []
    drawn, have = 0, 0
    while have < n:
        configs = draw_configs(max(2 * (n - have), 64), seed + drawn)
        drawn += 1
        behind = configs[start_strata(configs) == "behind"]
        kept.append(behind)
        have += len(behind)
    configs = np.concatenate(kept)[:n]
    cfg = ArenaConfig().fault_free()
    env = VectorArena(n, config=cfg, seed=seed)
    try:
        obs, _ = env.reset(
            seed=seed, options={"robot": configs[:, :3].copy(), "can": configs[:, 3:].copy()}
        )
    finally:
        env.close()
    left = world.can_in_robot_frame(configs[:, :3], configs[:, 3:])[:, 1] > 0
    return np.asarray(obs["scans"], np.float32), np.asarray(obs["present"], bool), left


def _first_step(net: torch.nn.Module, n: int) -> tuple[torch.Tensor, ...]:
    """The previous-action input of an episode's first state (none), for a network that reads
    it: the states here are starts."""
    if not takes_prev_action(net):
        return ()
    return (torch.full((n,), PREV_NONE, dtype=torch.int64),)


def _features(net: torch.nn.Module, scans: np.ndarray, present: np.ndarray) -> torch.Tensor:
    with torch.no_grad():
        s, p = torch.from_numpy(scans), torch.from_numpy(present)
        f = cast(QNetwork, net).fc1_input(s, p, *_first_step(net, len(s)))
        fc1 = cast(torch.nn.Linear, net.fc1)
        return torch.nn.functional.linear(f, fc1.weight, fc1.bias).relu()


def _turns_towards(
    net: torch.nn.Module, scans: np.ndarray, present: np.ndarray, left: np.ndarray
) -> float:
    """Share of the states where Q(turn towards the can) > Q(turn away from it)."""
    from fusionrl.core.spec import ACTIONS

    cw, ccw = ACTIONS.index("rotate_cw"), ACTIONS.index("rotate_ccw")
    with torch.no_grad():
        prev = _first_step(net, len(scans))
        q = net(torch.from_numpy(scans), torch.from_numpy(present), *prev).double().numpy()
    towards = np.where(left, q[:, ccw], q[:, cw])
    away = np.where(left, q[:, cw], q[:, ccw])
    return float((towards > away).mean())


def _held_out_accuracy(x: torch.Tensor, y: np.ndarray, *, l2: float = 1e-3) -> float:
    """Fit on the even rows, score on the odd ones."""
    x = x.double()
    mean, std = x[0::2].mean(0), x[0::2].std(0).clamp_min(1e-6)
    x = (x - mean) / std
    t = torch.from_numpy(y.astype(np.float64))
    fit_x, fit_t, test_x, test_t = x[0::2], t[0::2], x[1::2], t[1::2]
    w = torch.zeros(x.shape[1], dtype=torch.float64, requires_grad=True)
    b = torch.zeros((), dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], max_iter=200, line_search_fn="strong_wolfe")

    def closure() -> torch.Tensor:
        opt.zero_grad()
        logits = fit_x @ w + b
        loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, fit_t)
        loss = loss + l2 * (w * w).sum()
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        return float((((test_x @ w + b) > 0).double() == test_t).double().mean())


def side_readout(net: torch.nn.Module, *, states: int = 4000, seed: int = 4321) -> Readout:
    """The read-out of the can's side from ``net``'s fc1 features on ``states`` behind states."""
    torch.manual_seed(0)
    net = net.eval()
    scans, present, left = behind_states(states, seed)
    accuracy = _held_out_accuracy(_features(net, scans, present), left)
    blind = scans.copy()
    blind[:, 1:] = 0.0
    gone = present.copy()
    gone[:, 1:] = False
    without = _held_out_accuracy(_features(net, blind, gone), left)
    held = left[1::2]
    majority = float(max(held.mean(), 1 - held.mean()))
    return Readout(
        states,
        accuracy,
        without,
        majority,
        turns_towards=_turns_towards(net, scans, present, left),
        turns_towards_without_corners=_turns_towards(net, blind, gone, left),
    )
