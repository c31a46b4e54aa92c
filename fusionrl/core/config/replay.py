"""The replay service: table size, sampling gate and rate limit, snapshots (Reverb's vocabulary)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from fusionrl.core.config.base import RoleConfig


class ReplayConfig(RoleConfig):
    capacity: int = Field(
        1_000_000, ge=1, description="Transitions kept; FIFO eviction (paper Sec. V)."
    )
    obs_rows_per_transition: float = Field(
        1.05,
        gt=1.0,
        le=2.0,
        description="Observation rows per transition slot. Each observation is stored once; an "
        "episode of L steps needs L+1 rows, so 1.05 keeps the full capacity for episodes of 20+ "
        "steps (paper Sec. V: at most 100); shorter episodes: the table holds fewer, at least "
        "half.",
    )
    min_size_to_sample: int = Field(
        1_000, ge=1, description="No sample is served before the table holds this many."
    )
    samples_per_insert: float | None = Field(
        None, gt=0, description="Rate limit: sampled transitions per inserted one (None: off)."
    )
    samples_per_insert_tolerance: float = Field(
        50_000.0, gt=0, description="Slack of the rate limiter, in sampled transitions."
    )
    sample_wait_s: float = Field(
        1.0, gt=0, description="Longest a sample query waits for the gate or the limiter."
    )
    max_batch_size: int = Field(4096, ge=1, description="Upper bound on a query's batch_size.")
    max_batches_per_query: int = Field(256, ge=1, description="Upper bound on num_batches.")
    ident: str = Field("replay", description="Id in stats/replay/<id> and alive/replay/<id>.")
    snapshot_dir: str | None = Field(None, description="Where snapshots go; None: no snapshots.")
    snapshot_period_s: float = Field(300.0, gt=0, description="Seconds between periodic snapshots.")
    snapshots_kept: int = Field(2, ge=1, description="Complete snapshots kept on disk.")
    log: bool = Field(
        True,
        description="With snapshot_dir: append every accepted message to a log between "
        "snapshots, replayed at start (fusionrl/replay/log.py), "
        "so a killed replay loses nothing it "
        "accepted.",
    )
    log_fsync_period_s: float = Field(
        1.0,
        ge=0,
        description="Longest time between fsyncs of the log (Redis' appendfsync everysec); a "
        "power cut loses at most this much, a killed process nothing; 0: fsync every message.",
    )
    stats_period_s: float = Field(1.0, gt=0, description="Seconds between stats records.")
    ingest_queue_messages: int = Field(
        32, ge=1, description="Experience messages buffered before back-pressure on the actors."
    )
    seed: int = Field(0, description="Seed of the sampler.")
    seq_window: int = Field(
        1024,
        ge=1,
        le=1 << 20,
        description="Sequence numbers remembered per sender (fusionrl/replay/sequence.py): "
        "a repeat "
        "inside it is a duplicate, a jump beyond it a suspect message, not that many lost "
        "batches.",
    )
    reward_min_per_step: float = Field(
        -1.0,
        description="Lowest reward of one arena step (fusionrl/arena/world.py: a collision or a "
        "failed grip, and the distance reward at its farthest); a k-step return below k times "
        "this is refused as bad_reward_range.",
    )
    reward_max_per_step: float = Field(
        0.0,
        description="Highest reward of one arena step (0: the can at the grip spot); a k-step "
        "return above max(this, k times this) is refused as bad_reward_range.",
    )
    sampling: Literal["uniform", "prioritized"] = Field(
        "uniform",
        description="uniform: every stored transition equally likely (paper Sec. V); "
        "prioritized: proportional prioritized replay (Schaul et al. 2016), the learner sends "
        "new |TD| priorities back on replay/priorities (docs/replay.md).",
    )
    priority_alpha: float = Field(
        0.6,
        ge=0,
        le=1,
        description="Prioritized: P(i) ~ (|TD_i| + eps)^alpha; 0 is uniform (Schaul et al.: 0.6).",
    )
    priority_beta: float = Field(
        0.4,
        ge=0,
        le=1,
        description="Prioritized: importance-sampling exponent at the learner's first update "
        "(Schaul et al.: 0.4).",
    )
    priority_beta_final: float = Field(
        1.0,
        ge=0,
        le=1,
        description="Prioritized: beta reached at the learner's last update, linearly over "
        "learner.total_updates (the learner sends its step; 1 corrects the bias fully).",
    )
    priority_eps: float = Field(
        1e-6,
        gt=0,
        description="Prioritized: added to |TD| so that a transition of TD 0 is still drawn.",
    )

    @property
    def obs_rows(self) -> int:
        return self.capacity + max(2, int(self.capacity * (self.obs_rows_per_transition - 1.0)))

    @property
    def guaranteed_size(self) -> int:
        """What the table holds whatever the episode lengths (see fusionrl/replay/storage.py)."""
        return max(1, min(self.capacity, (self.capacity - 1) // 2))

    @model_validator(mode="after")
    def _no_deadlock(self) -> ReplayConfig:
        if self.reward_min_per_step > self.reward_max_per_step:
            raise ValueError(
                f"reward_min_per_step={self.reward_min_per_step} exceeds reward_max_per_step="
                f"{self.reward_max_per_step}: every experience message would be refused"
            )
        if self.min_size_to_sample > self.capacity:
            raise ValueError(
                f"min_size_to_sample={self.min_size_to_sample} exceeds capacity={self.capacity}: "
                "the table could never be sampled"
            )
        if self.min_size_to_sample > self.guaranteed_size:
            raise ValueError(
                f"min_size_to_sample={self.min_size_to_sample} exceeds half the capacity "
                f"({self.guaranteed_size} of capacity={self.capacity}): with one-step episodes "
                "every transition stores two observations and the table would never reach it"
            )
        if self.priority_beta_final < self.priority_beta:
            raise ValueError(
                f"priority_beta_final={self.priority_beta_final} is below priority_beta="
                f"{self.priority_beta}: beta is annealed upwards, towards 1"
            )
        spi = self.samples_per_insert
        if spi is not None and self.samples_per_insert_tolerance < max(1.0, spi):
            raise ValueError(
                f"samples_per_insert_tolerance={self.samples_per_insert_tolerance} is below "
                f"max(1, samples_per_insert={spi}): the limiter could refuse every sample"
            )
        return self
