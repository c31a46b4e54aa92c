"""The replay service: table size, sampling gate and rate limit, snapshots (Reverb's vocabulary)."""

from __future__ import annotations

from pydantic import Field, model_validator

from fusion.config.base import RoleConfig


class ReplayConfig(RoleConfig):
    capacity: int = Field(
        1_000_000, ge=1, description="Transitions kept; FIFO eviction (paper Sec. V)."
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
    max_batches_per_query: int = Field(256, ge=1, description="Upper bound on num_batches.")
    snapshot_dir: str | None = Field(None, description="Where snapshots go; None: no snapshots.")
    snapshot_period_s: float = Field(300.0, gt=0, description="Seconds between periodic snapshots.")
    stats_period_s: float = Field(1.0, gt=0, description="Seconds between stats records.")
    seed: int = Field(0, description="Seed of the sampler.")

    @model_validator(mode="after")
    def _no_deadlock(self) -> ReplayConfig:
        if self.min_size_to_sample > self.capacity:
            raise ValueError(
                f"min_size_to_sample={self.min_size_to_sample} exceeds capacity={self.capacity}: "
                "the table could never be sampled"
            )
        return self
