"""What the task makes possible: a batch that passed the wire schema (fusionrl/core/wire.py) but
holds a value no arena can produce is refused with its own reason (docs/replay.md, Wire usage).

fusionrl/core/wire.py checks the schema (shapes, finite rewards, action range, 0/1 flags); this
module checks the task's numbers, which come from the configuration:

* ``bad_reward_range``: every per-step reward of the arena lies in
  [``reward_min_per_step``, ``reward_max_per_step``] = [-1, 0] (fusionrl/arena/world.py: the
  normalised negative distance, -1 for a collision or a failed grip). An n-step return
  R = r_0 + gamma r_1 + ... + gamma^(k-1) r_(k-1) with gamma in [0, 1] (fusionrl/actors/nstep.py)
  lies in [min(lo, k lo), max(hi, k hi)]: for the arena, -k <= R <= 0, with k = ``bootstrap_steps``.
* ``bad_episode_step``: s is step t of its episode and s' is k steps later, so
  t + k <= ``max_episode_steps`` (the arena's time limit).
* ``bad_end_flags``: ``terminated`` (a grip) and ``truncated`` (the time limit, only when no
  grip) never hold together (fusionrl/arena/core.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusionrl.core.wire import Transitions, WireError

__all__ = ["Plausibility"]


@dataclass(frozen=True)
class Plausibility:
    reward_min_per_step: float
    reward_max_per_step: float
    max_episode_steps: int

    def check(self, batch: Transitions) -> None:
        """Raise :class:`WireError` naming the first impossible value of ``batch``."""
        k = batch.bootstrap_steps.astype(np.float64)
        lo, hi = self.reward_min_per_step, self.reward_max_per_step
        r = batch.reward.astype(np.float64)
        bad = (r < np.minimum(lo, k * lo)) | (r > np.maximum(hi, k * hi))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise WireError(
                "bad_reward_range",
                f"reward {float(r[i]):.6g} of a {int(k[i])}-step return outside "
                f"[{min(lo, k[i] * lo):g}, {max(hi, k[i] * hi):g}] "
                f"(per step {lo:g}..{hi:g})",
            )
        last = batch.episode_step.astype(np.int64) + batch.bootstrap_steps.astype(np.int64)
        if last.size and int(last.max()) > self.max_episode_steps:
            i = int(np.argmax(last))
            raise WireError(
                "bad_episode_step",
                f"episode_step {int(batch.episode_step[i])} + bootstrap_steps "
                f"{int(batch.bootstrap_steps[i])} beyond the time limit of "
                f"{self.max_episode_steps} steps",
            )
        if (batch.terminated & batch.truncated).any():
            raise WireError("bad_end_flags", "terminated and truncated both set")
