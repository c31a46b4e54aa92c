"""Supervised pre-training of the trunk on the simulator's privileged view
(``learner.pretrain_bearing_updates``), before the first DQN update.

The privileged auxiliary loss (:class:`fusionrl.learner.rules.AuxLoss`) asks fc1's features for
the can's bearing in the robot's frame, but at the DQN's pace (32 samples per update, RMSProp's
3e-4 annealed) the trunk learns it slowly: on states where only the corner lidars see the can, a
linear read-out of its side reached 0.80-0.84 at 35,000 updates (docs/learning.md). Fitted on
its own, with Adam at 1e-3 on 256 random states a step, the same network and head learn it in a
few thousand steps. :func:`pretrain_bearing` does that on :func:`privileged_states` (random
starts of the vector arena, drawn here), then copies the online network into the target; the
head goes on into the DQN phase with the aux loss, which keeps what the trunk learned.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch

from fusionrl.core.config import ArenaConfig
from fusionrl.core.spec import PREV_ACTIONS
from fusionrl.learner.rules import swap_corners
from fusionrl.models import QNetwork, takes_prev_action

if TYPE_CHECKING:
    from fusionrl.learner.step import Learner

__all__ = ["privileged_states", "pretrain_bearing"]

_CHUNK = 4096  # arenas reset at once: 4,096 random states in about 0.1 s


def privileged_states(
    n: int, *, seed: int, arena: ArenaConfig | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` random start states of the vector arena (every sensor present, faults off):
    (scans (n, 3, 128) float32 metres, present (n, 3) bool, the can in the robot's frame
    (n, 2) float32), drawn with ``seed``."""
    from fusionrl.arena import VectorArena, world

    if n < 1:
        raise ValueError(f"pretrain_bearing_states: need >= 1, got {n}")
    cfg = (arena or ArenaConfig()).fault_free()
    k = min(n, _CHUNK)
    scans, present, can = [], [], []
    env = VectorArena(k, config=cfg, seed=seed)
    try:
        have, draw = 0, 0
        while have < n:
            obs, _ = env.reset(seed=seed + draw)
            draw += 1
            robot, where = env.poses()
            scans.append(np.asarray(obs["scans"], np.float32))
            present.append(np.asarray(obs["present"], bool))
            can.append(world.can_in_robot_frame(robot, where).astype(np.float32))
            have += k
    finally:
        env.close()
    return np.concatenate(scans)[:n], np.concatenate(present)[:n], np.concatenate(can)[:n]


def pretrain_bearing(
    learner: Learner,
    states: tuple[np.ndarray, np.ndarray, np.ndarray],
    *,
    updates: int,
    batch_size: int,
    lr: float,
    seed: int = 0,
    progress: Callable[[int, dict[str, float]], None] | None = None,
) -> dict[str, Any]:
    """Fit the online network's trunk and fc1, with the aux loss's head, to the can's bearing on
    ``states`` (:func:`privileged_states`) for ``updates`` steps of Adam (``lr``) on
    ``batch_size`` rows drawn with replacement; then the target network takes the online one's
    weights. ``progress(step, metrics)`` is called every 500 steps and at the end. With
    ``learner.pretrain_threads`` torch runs that many threads meanwhile, as many as before after.
    Returns the last 500 steps' mean loss and side accuracy (the share of rows whose predicted
    side, the sign of the bearing's sine, is right), the steps and the seconds."""
    aux = learner.aux
    if aux is None:
        raise ValueError("pretrain_bearing_updates needs aux_weight > 0: the aux loss's head")
    online = learner.state.online
    device = learner.device
    scans = torch.from_numpy(states[0]).to(device)
    present = torch.from_numpy(states[1]).to(device)
    can = torch.from_numpy(states[2]).to(device)
    # a network that reads the previous action gets a random one per row (0..6 or none): the
    # bearing must be read from the scans whatever was done before
    takes_prev = takes_prev_action(online)
    prev_gen = torch.Generator(device="cpu").manual_seed(seed + 1)
    prev_all = torch.randint(0, PREV_ACTIONS, (scans.shape[0],), generator=prev_gen).to(device)
    target = can / can.norm(dim=1, keepdim=True).clamp_min(1e-6)  # (cos, sin) of the bearing
    params = [*online.parameters(), *aux.head.parameters()]
    optimizer = torch.optim.Adam(params, lr=lr)
    fc1 = cast(torch.nn.Linear, online.fc1)
    gen = torch.Generator(device="cpu").manual_seed(seed)
    n, t0 = scans.shape[0], time.monotonic()
    sums, counted = torch.zeros(2), 0
    metrics: dict[str, float] = {"loss": float("nan"), "side_acc": float("nan")}
    online.train()
    threads_before = torch.get_num_threads()
    if learner.cfg.pretrain_threads is not None:  # the cores are the pre-training's meanwhile
        torch.set_num_threads(learner.cfg.pretrain_threads)
    try:
        for step in range(1, updates + 1):
            rows = torch.randint(0, n, (batch_size,), generator=gen).to(device)
            x, flags = scans[rows], present[rows]
            swap = learner.swap_rows(batch_size)  # the 180-degree symmetry, if the run uses it
            if swap is not None:
                x, flags = swap_corners(x, swap), swap_corners(flags, swap)
            prev = (prev_all[rows],) if takes_prev else ()
            feats = cast(QNetwork, online).fc1_input(x, flags, *prev)
            z = torch.nn.functional.linear(feats, fc1.weight, fc1.bias).relu()
            pred = aux.head(z)
            loss = torch.nn.functional.mse_loss(pred, target[rows])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            with torch.no_grad():
                side = ((pred[:, 1] > 0) == (target[rows, 1] > 0)).float().mean()
                sums += torch.stack((loss.detach(), side)).cpu()
            counted += 1
            if step % 500 == 0 or step == updates:
                metrics = {"loss": float(sums[0]) / counted, "side_acc": float(sums[1]) / counted}
                sums.zero_()
                counted = 0
                if progress is not None:
                    progress(step, metrics)
    finally:
        torch.set_num_threads(threads_before)
    online.zero_grad(set_to_none=True)
    learner.state.target.load_state_dict(online.state_dict())
    return {**metrics, "updates": updates, "seconds": time.monotonic() - t0}
