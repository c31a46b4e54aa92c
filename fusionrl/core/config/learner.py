"""The learner: architecture, the double-DQN rule of Sec. V, publishing and checkpoints."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from fusionrl.core.config.base import RoleConfig
from fusionrl.core.spec import (
    ARCHITECTURES,
    PREV_ACTION_ARCHITECTURES,
    AnyArchitecture,
    Architecture,
)

__all__ = ["ARCHITECTURES", "Architecture", "LearnerConfig"]


class LearnerConfig(RoleConfig):
    architecture: AnyArchitecture = Field(
        "late-acc",
        description="Q-network: one of Table I's seven, or a variant beside them, late-acc-prev "
        "or single-prev (late-acc or single reading the previous action too; not the "
        "reproduction's).",
    )
    mode: Literal["dqn", "refine"] = Field(
        "dqn", description="dqn: Eq. 2 with double Q-learning; refine: Eq. 3 from a teacher."
    )
    teacher: str | None = Field(None, description="Teacher weights (safetensors) for mode=refine.")
    total_updates: int = Field(1_500_000, ge=1, description="Budget in minibatches (paper: 1.5M).")
    batch_size: int = Field(32, ge=1, description="Minibatch size (paper: 32).")
    lr: float = Field(1e-4, gt=0, description="RMSProp learning rate (paper: 1e-4).")
    lr_final: float | None = Field(
        None,
        gt=0,
        description="Anneal the learning rate linearly from lr to this over total_updates "
        "(None: a constant lr, as the paper).",
    )
    lr_warmup_updates: int = Field(
        0,
        ge=0,
        description="Raise the learning rate linearly from lr / N over the first N updates "
        "(RMSProp's first steps are up to 3x lr while its mean square fills; "
        "fusionrl/learner/rules.py). "
        "0: none, as the paper.",
    )
    gamma: float = Field(0.99, ge=0, le=1, description="Discount factor.")
    huber_delta: float = Field(1.0, gt=0, description="Pseudo-Huber delta.")
    advantage_alpha: float = Field(
        0.0,
        ge=0,
        lt=1,
        description="Advantage learning (Bellemare et al. 2016): the target less alpha times "
        "the target network's action gap at s; it keeps the optimal policy and widens the gap "
        "between the best action and the rest. 0: Eq. 2 as the paper.",
    )
    demo_margin_weight: float = Field(
        0.0,
        ge=0,
        description="DQfD's large-margin loss (Hester et al. 2018), weighted by this: on each "
        "sampled demonstration (a guided episode's step that the scripted controller chose), "
        "max_a [Q(s, a) + demo_margin if a differs from its action] - Q(s, its action), so the "
        "controller's action stays ahead of the rest by a margin. 0: off, as the paper.",
    )
    demo_margin: float = Field(
        0.8, gt=0, description="The margin of demo_margin_weight's loss (DQfD: 0.8)."
    )
    aux_weight: float = Field(
        0.0,
        ge=0,
        description="A privileged auxiliary loss, weighted by this (double DQN only): a "
        "training-only head on the network's fused features (fc1's output) regresses the can's "
        "bearing in the robot's frame, which the simulator knows; the actors "
        "then send that view with each transition. The head is not part of the network: weights "
        "files and exports hold Table I's network alone. 0: off, as the paper.",
    )
    aux_batches: int = Field(
        1,
        ge=1,
        le=64,
        description="aux_weight's loss runs on the privileged rows of this many recent "
        "minibatches (this one's and those before it): more samples for the trunk to learn "
        "where the can is, at the cost of one forward and backward pass over them.",
    )
    aux_hidden: int = Field(
        0,
        ge=0,
        description="Hidden units of aux_weight's head (one ReLU layer, then 2 outputs); 0: a "
        "linear head, so the bearing must be linear in fc1's features, as the Q-values are.",
    )
    turn_margin_weight: float = Field(
        0.0,
        ge=0,
        description="A privileged margin between the two turns, weighted by this (double DQN "
        "only; fusionrl.learner.rules.turn_margin_loss): where the simulator puts the can at "
        "least turn_margin_min_deg off the robot's heading, turning towards it must lead "
        "turning away by turn_margin; the actors then send the simulator's view with each "
        "transition. 0: off, as the paper.",
    )
    turn_margin: float = Field(0.8, gt=0, description="The margin of turn_margin_weight's loss.")
    turn_margin_min_deg: float = Field(
        90.0,
        ge=0,
        le=180,
        description="turn_margin_weight's loss applies where the can's bearing is at least this "
        "far off the heading (90: outside the robot lidar's 180 degrees).",
    )
    dqn_droppath_p: float = Field(
        0.0,
        ge=0,
        le=1,
        description="Sensor dropout in double DQN (not only in refine): each training row loses "
        "each corner lidar with this probability, its presence flag cleared in s and s' alike "
        "(the robot's own lidar is never dropped), so the network learns to act on whatever "
        "sensors arrive. Not in the bearing pre-training. 0: off, as the paper.",
    )
    corner_swap_p: float = Field(
        0.0,
        ge=0,
        le=1,
        description="The arena's 180-degree symmetry as data augmentation (double DQN and "
        "pretrain_bearing_updates): each training row has corner 1's and corner 2's scans and "
        "presence flags swapped with this probability (in s and s' alike), which is the same "
        "state seen from the arena rotated half a turn: the robot's lidar, the action, the "
        "reward and the can's place in the robot's frame are unchanged. 0: off, as the paper.",
    )
    pretrain_bearing_updates: int = Field(
        0,
        ge=0,
        description="Supervised pre-training of the trunk (fusionrl.learner.pretrain): this many "
        "Adam steps fitting fc1's features, through aux_weight's head, to the can's bearing on "
        "random states of the simulator, before the first DQN update (none after a resume); "
        "needs aux_weight > 0. They do not count in total_updates. 0: none, as the paper.",
    )
    pretrain_bearing_states: int = Field(
        100_000, ge=1, description="Random states drawn for pretrain_bearing_updates."
    )
    pretrain_bearing_lr: float = Field(
        1e-3, gt=0, description="Adam's learning rate for pretrain_bearing_updates."
    )
    pretrain_threads: int | None = Field(
        None,
        ge=1,
        description="torch intra-op threads for pretrain_bearing_updates only (the actors wait "
        "for the first weights meanwhile). None: threads. On the 2-core VM 2 threads were "
        "slower than 1 (22 against 18.7 ms a step, docs/learning.md): for machines of more "
        "cores.",
    )
    pretrain_updates: int = Field(
        0,
        ge=0,
        description="DQfD's pre-training (Hester et al. 2018): this many updates on scripted "
        "demonstrations (every episode driven by the scripted controller) before the first "
        "DQN update, with the run's losses (TD, demo_margin_weight's margin, aux_weight's "
        "privileged loss) at the constant lr; they do not count in total_updates and the "
        "demonstrations stay in the replay. In `fusion probe` only (the learner process refuses "
        "it). 0: none, as the paper.",
    )
    pretrain_transitions: int = Field(
        50_000, ge=1, description="Scripted transitions collected for pretrain_updates."
    )
    pretrain_batch_size: int = Field(
        256, ge=1, description="Minibatch size of pretrain_updates's updates."
    )
    target_update: Literal["soft", "hard"] = Field("soft", description="Slow-moving target kind.")
    target_tau: float = Field(0.005, gt=0, le=1, description="Soft target update rate per update.")
    target_period_updates: int = Field(2_000, ge=1, description="Hard target copy period.")
    droppath_p: float = Field(
        0.5, ge=0, le=1, description="DropPath rate per remote sensor (refine)."
    )
    ray_dropout_p: float = Field(
        0.025, ge=0, le=1, description="Input ray dropout (refine, Sec. V-C)."
    )
    publish_period_updates: int = Field(
        100, ge=1, description="Weights are broadcast every N updates."
    )
    checkpoint_period_s: float = Field(60.0, gt=0, description="Seconds between checkpoints.")
    checkpoint_dir: str | None = Field(None, description="Where checkpoints go; None: none.")
    checkpoint_keep: int = Field(
        3, ge=1, description="Newest checkpoints kept; older ones are deleted."
    )
    tensorboard_dir: str | None = Field(None, description="TensorBoard log folder; None: none.")
    batches_per_fetch: int = Field(16, ge=1, description="Batches fetched per replay query.")
    prefetch_fetches: int = Field(4, ge=1, description="Queries kept in flight / queued.")
    sample_timeout_s: float = Field(
        1.0, gt=0, description="Longest one wait for a sampled batch before stats are refreshed."
    )
    priority_period_updates: int = Field(
        8,
        ge=1,
        description="With a prioritized replay: the new |TD| of this many updates' minibatches "
        "go back in one message on replay/priorities (one put, not one per update).",
    )
    stats_period_s: float = Field(1.0, gt=0, description="Seconds between stats records.")
    device: str = Field("auto", description="auto (CUDA when present), cpu or cuda.")
    threads: int = Field(
        1,
        ge=1,
        description="torch intra-op threads on CPU. 1 by default: with the router, replay and "
        "actors on the same cores, 2 OpenMP threads ran an update 2-50x slower (busy-waiting "
        "threads that lose their core; docs/actor-learner.md).",
    )
    seed: int = Field(0, description="Seed of the networks' initialisation.")

    @model_validator(mode="after")
    def _teacher_for_refine(self) -> LearnerConfig:
        if self.mode == "refine" and not self.teacher:
            raise ValueError("mode=refine needs teacher (a late-acc weights file)")
        if self.mode == "refine" and self.takes_prev_action:
            raise ValueError(
                f"architecture={self.architecture}: mode=refine (DropPath, Eq. 3) is for Table "
                "I's acc-dp; a network that reads the previous action trains in mode dqn"
            )
        if self.pretrain_bearing_updates and (self.aux_weight <= 0 or self.mode != "dqn"):
            raise ValueError(
                "pretrain_bearing_updates needs aux_weight > 0 in mode dqn (its head and the aux "
                "loss that keeps what the pre-training taught)"
            )
        return self

    @property
    def takes_prev_action(self) -> bool:
        """The network reads the previous action (late-acc-prev, single-prev): the actors send each
        transition's previous actions of s and s' (``Transitions.prev_action``)."""
        return self.architecture in PREV_ACTION_ARCHITECTURES

    @property
    def privileged(self) -> bool:
        """A loss of this learner reads the simulator's view of the can (``aux_weight``,
        ``turn_margin_weight``): the actors must send it with each transition."""
        return self.mode == "dqn" and (self.aux_weight > 0 or self.turn_margin_weight > 0)
