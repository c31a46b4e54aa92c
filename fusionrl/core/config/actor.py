"""The actor: arenas, exploration (Sec. V), the policy it runs and experience publishing."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from fusionrl.core.config.base import RoleConfig
from fusionrl.core.spec import ALL_ARCHITECTURES


class ActorConfig(RoleConfig):
    num_envs: int = Field(16, ge=1, description="Arenas stepped as one batch (K).")
    architecture: str | None = Field(
        None,
        description="Architecture the weights must have (None: whatever the learner publishes).",
    )
    policy: Literal["epsilon-greedy", "greedy"] = Field(
        "epsilon-greedy",
        description="epsilon-greedy: epsilon annealed with the learner's step (Sec. V); greedy: "
        "fixed greedy_epsilon, e.g. a teacher generating refinement data (Sec. V-C).",
    )
    epsilon_start: float = Field(1.0, ge=0, le=1, description="Exploration at learner step 0.")
    epsilon_end: float = Field(0.1, ge=0, le=1, description="Floor of the annealing (paper: 0.1).")
    epsilon_decay_updates: float = Field(
        100_000.0, gt=0, description="e-folding learner steps of the exponential annealing."
    )
    greedy_epsilon: float = Field(
        0.0, ge=0, le=1, description="Fixed epsilon of policy=greedy (0: purely greedy)."
    )
    apex_epsilons: bool = Field(False, description="Ape-X fixed per-actor epsilons instead.")
    apex_alpha: float = Field(
        7.0, gt=0, description="Ape-X epsilon_i = 0.4 ** (1 + i/(N-1) * alpha)."
    )
    apex_num_actors: int = Field(8, ge=1, description="N of the Ape-X formula (actor index mod N).")
    weights_path: str | None = Field(
        None,
        description="Act with this fixed weights file (a teacher), not the learner's weights.",
    )
    hide_remote_p: float = Field(
        0.0,
        ge=0,
        le=1,
        description="Per episode, the chance that each corner sensor is hidden from the policy's "
        "input (not from the experience it records): a refinement student acting as it will be "
        "used (fusion refine --data student). 0: the policy sees what the arena gives.",
    )
    weights_wait_s: float = Field(
        10.0,
        ge=0,
        description="How long a new actor waits for weights/latest before acting randomly.",
    )
    replay_wait_s: float = Field(
        10.0,
        ge=0,
        description="How long to wait for a replay's liveliness token before acting: experience "
        "put while no replay subscribes is lost.",
    )
    weights_poll_s: float = Field(5.0, gt=0, description="Fallback poll of weights/latest.")
    publish_batch: int = Field(
        256,
        ge=1,
        description="Transitions per experience message (shrunk like the pacing when "
        "budget_actors is set, so the run holds back at most budget_actors x this).",
    )
    insert_queue: int = Field(64, ge=1, description="Messages queued before back-pressure.")
    insert_timeout_s: float = Field(
        10.0, gt=0, description="Longest one insert waits on a full queue before it is retried."
    )
    unacked_messages: int = Field(
        64,
        ge=1,
        description="Experience messages put and kept until the replay acknowledges them "
        "(resent after a timeout or a replay restart); when that many wait, the actor waits "
        "too (back-pressure). Keep it below replay.seq_window.",
    )
    ack_timeout_s: float = Field(
        5.0,
        gt=0,
        description="An unacknowledged message is put again this long after its last put.",
    )
    stats_period_s: float = Field(1.0, gt=0, description="Seconds between stats records.")
    max_env_steps_per_s: float | None = Field(
        None,
        gt=0,
        description="Throttle of this actor (shared like the pacing when budget_actors is set; "
        "None: as fast as possible).",
    )
    env_steps_per_update: float | None = Field(
        None,
        gt=0,
        description="Pace acting to learning: this actor takes at most warmup_env_steps + "
        "env_steps_per_update x (the learner's step, read from the newest weights) env steps, "
        "so every run gets the same data per update whatever the machine's speed; the replay's "
        "samples_per_insert limits the other side. None: no pacing.",
    )
    warmup_env_steps: int = Field(
        0, ge=0, description="Env steps allowed before the learner's first update (pacing)."
    )
    budget_actors: int | None = Field(
        None,
        ge=1,
        description="One experience budget for the whole run, sized for this many actors: with "
        "more actors alive (their liveliness tokens), each one's warmup_env_steps, "
        "env_steps_per_update, max_env_steps_per_s and publish_batch are scaled by "
        "budget_actors / alive, so "
        "the run takes at most budget_actors x env_steps_per_update env steps per update "
        "whatever its number of actors (fusionrl/actors/pacing.py). None: every rate is per actor.",
    )
    max_pause_s: float = Field(
        2.0,
        gt=0,
        description="Longest a paced actor waits for the learner without acting: a stalled "
        "learner (or a replay short of its min size) never deadlocks the run.",
    )
    max_env_steps: int | None = Field(
        None, ge=1, description="Stop after this many env steps (None: run until stopped)."
    )
    guided_episode_p: float = Field(
        0.0,
        ge=0,
        le=1,
        description="Share of episodes driven by the scripted controller, which reads the true "
        "poses (guided exploration, simulation only; fusionrl/actors/guide.py). "
        "0: none, as the paper.",
    )
    guided_epsilon: float = Field(
        0.1, ge=0, le=1, description="Random actions mixed into a guided episode."
    )
    guided_until_updates: int | None = Field(
        None, ge=0, description="No new guided episode after this learner step (None: never)."
    )
    guided_handover_steps: int = Field(
        0,
        ge=0,
        le=1000,
        description="A guided episode lets the policy act for a uniform 0..N steps before the "
        "controller takes over from where the robot is (fusionrl/actors/guide.py); "
        "0: guided from the "
        "first step.",
    )
    guided_rescue_steps: int = Field(
        0,
        ge=0,
        le=1000,
        description="In an episode the policy drives, the controller takes over for the rest of "
        "it when the grip spot came no nearer to the can by guided_rescue_progress_m over this "
        "many steps (a loop, a wall, hovering; its actions are demonstrations; "
        "fusionrl/actors/guide.py); 0: no rescue.",
    )
    guided_rescue_progress_m: float = Field(
        0.06,
        gt=0,
        le=10,
        description="The progress a rescue waits for, metres (0.06: one translation step).",
    )
    n_step: int = Field(
        1,
        ge=1,
        le=100,
        description="n of the n-step returns the actor computes (discounted with learner.gamma, "
        "cut at a grip, bootstrapped with gamma^k at the time limit); 1: the paper's rule.",
    )
    seed: int = Field(0, description="Base seed; each actor adds its index.")

    @field_validator("architecture")
    @classmethod
    def _known_architecture(cls, v: str | None) -> str | None:
        if v is not None and v not in ALL_ARCHITECTURES:
            raise ValueError(f"unknown architecture {v!r}; known: {', '.join(ALL_ARCHITECTURES)}")
        return v

    @model_validator(mode="after")
    def _epsilon_order(self) -> ActorConfig:
        if self.epsilon_end > self.epsilon_start:
            raise ValueError(
                f"epsilon_end={self.epsilon_end} exceeds epsilon_start={self.epsilon_start}"
            )
        return self
