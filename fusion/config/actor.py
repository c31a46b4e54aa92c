"""The actor: how many arenas, exploration (Sec. V) and experience publishing."""

from __future__ import annotations

from pydantic import Field, model_validator

from fusion.config.base import RoleConfig


class ActorConfig(RoleConfig):
    num_envs: int = Field(16, ge=1, description="Arenas stepped as one batch (K).")
    architecture: str = Field("late-acc", description="Q-network the actor runs (Table I).")
    epsilon_start: float = Field(1.0, ge=0, le=1, description="Exploration at learner step 0.")
    epsilon_end: float = Field(0.1, ge=0, le=1, description="Floor of the annealing (paper: 0.1).")
    epsilon_decay_updates: float = Field(
        100_000.0, gt=0, description="e-folding learner steps of the exponential annealing."
    )
    apex_epsilons: bool = Field(False, description="Ape-X fixed per-actor epsilons instead.")
    apex_alpha: float = Field(
        7.0, gt=0, description="Ape-X epsilon_i = 0.4 ** (1 + i/(N-1) * alpha)."
    )
    policy: str = Field(
        "epsilon-greedy", description="epsilon-greedy, or teacher-greedy for refinement data."
    )
    publish_batch: int = Field(256, ge=1, description="Transitions per experience message.")
    insert_queue: int = Field(64, ge=1, description="Messages queued before back-pressure.")
    weights_poll_s: float = Field(5.0, gt=0, description="Fallback poll of weights/latest.")
    stats_period_s: float = Field(1.0, gt=0, description="Seconds between stats records.")
    max_env_steps_per_s: float | None = Field(
        None, gt=0, description="Throttle (None: as fast as possible)."
    )
    seed: int = Field(0, description="Base seed; each actor adds its index.")

    @model_validator(mode="after")
    def _epsilon_order(self) -> ActorConfig:
        if self.epsilon_end > self.epsilon_start:
            raise ValueError(
                f"epsilon_end={self.epsilon_end} exceeds epsilon_start={self.epsilon_start}"
            )
        return self
