"""Scripted demonstrations for the learner's pre-training (``learner.pretrain_updates``).

DQfD (Hester et al. 2018) pre-trains its Q-network on demonstrations before it acts: the TD
loss, the large margin on the demonstrator's actions and, here, the privileged auxiliary loss
(``learner.aux_weight``). :func:`scripted_demonstrations` drives K arenas with the scripted
controller in every episode (``actor.guided_epsilon`` random actions mixed in, as a guided
episode has) through the actor's own step, so the transitions are those of a guided episode
in every field: n-step returns, the demonstration flags, the simulator's privileged view.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np

from fusionrl.actors.acting import ActorStep, NetworkPolicy
from fusionrl.core.config import ActorConfig
from fusionrl.core.spec import NUM_ACTIONS
from fusionrl.core.wire import Transitions

__all__ = ["scripted_demonstrations"]


def scripted_demonstrations(
    env: Any,
    cfg: ActorConfig,
    *,
    transitions: int,
    gamma: float,
    seed: int,
    privileged: bool,
    prev_action: bool = False,
) -> Iterator[Transitions]:
    """At least ``transitions`` transitions from ``env`` (K arenas, reset here), every episode
    driven by the scripted controller, in the chunks the actor step completes; the n-step
    queues' remainder comes last, so nothing acted is lost."""
    if transitions < 1:
        raise ValueError(f"transitions: need >= 1, got {transitions}")
    guided = cfg.model_copy(
        update={"guided_episode_p": 1.0, "guided_until_updates": None, "hide_remote_p": 0.0}
    )
    acting = ActorStep(
        env,
        guided,
        gamma=gamma,
        rng=np.random.default_rng(seed),
        episode_block=0,
        privileged=privileged,
        prev_action=prev_action,
    )
    acting.reset(seed=seed)
    nobody = NetworkPolicy(NUM_ACTIONS)  # no weights: every action is the controller's or random
    made = 0
    while made < transitions:
        done = acting.step(nobody, learner_step=0).transitions
        if done is not None and len(done):
            made += len(done)
            yield done
    if (rest := acting.flush()) is not None and len(rest):
        yield rest
