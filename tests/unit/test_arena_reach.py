"""The step sizes let 100 steps fetch the can from any start (paper Sec. V's claim).

The scripted controller of :mod:`fusionrl.arena.scripted` knows the true poses; it fetches the can
from every start but rare tight spots between the can and a wall.
"""

from __future__ import annotations

import numpy as np

from fusionrl.arena import world
from fusionrl.arena.core import ArenaBatch
from fusionrl.arena.scripted import Controller
from fusionrl.arena.vector_backend import VectorBackend
from fusionrl.core.config import ArenaConfig


def test_scripted_controller_fetches_the_can_within_100_steps() -> None:
    k = 120
    backend = VectorBackend()
    batch = ArenaBatch(backend, k, ArenaConfig())
    rng = np.random.default_rng(2024)
    batch.reset_rows(rng, np.arange(k))
    ctrl = [Controller(batch.robot[i], batch.can[i], backend) for i in range(k)]
    done = np.zeros(k, dtype=bool)
    steps_used = np.full(k, -1)
    for step in range(1, world.MAX_EPISODE_STEPS + 1):
        actions = np.array(
            [world.GRIP if done[i] else ctrl[i].act(batch.robot[i]) for i in range(k)]
        )
        result = batch.step(actions)
        for i in range(k):
            if not done[i]:
                ctrl[i].done(int(actions[i]), bool(result.collision[i]))
        newly = result.success & ~done
        steps_used[newly] = step
        done |= result.success
        if done.all():
            break
    failed = np.flatnonzero(~done)
    assert failed.size <= 1, f"{failed.size} starts not fetched in 100 steps, e.g. {failed[:5]}"
    assert np.median(steps_used[done]) < 60
