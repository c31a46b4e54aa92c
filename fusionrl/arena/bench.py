"""Env steps per second on one core: the pybullet single env and the vector backend at K arenas.

The floors: pybullet >= 1,000 env steps/s, vector with K = 64 >= 20,000 env steps/s, each
on one core. Uniformly random actions, episodes reset as they end (that cost is counted).

Each case reports two rates: per wall-clock second, and per CPU second of this process
(``time.process_time``). On an idle core they agree; on a shared machine the wall rate falls with
the load while the CPU rate stays the cost of a step, so the CPU rate is the one held to a floor.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from fusionrl.arena import world

FLOORS_ENV_STEPS_PER_S = {("pybullet", 1): 1_000.0, ("vector", 64): 20_000.0}


def pin_to_one_core(core: int | None = None) -> list[int]:
    """Restrict this process to one CPU (default: the lowest it may use); returns the set."""
    allowed = sorted(os.sched_getaffinity(0))
    chosen = allowed[0] if core is None else core
    if chosen not in allowed:
        raise ValueError(f"core: {chosen} is not among this process's CPUs {allowed}")
    os.sched_setaffinity(0, {chosen})
    return [chosen]


def _time_single(backend: str, seconds: float, seed: int) -> tuple[int, float, float]:
    from fusionrl.arena.env import SearchPickEnv

    env = SearchPickEnv(backend=backend)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    actions = rng.integers(0, world.NUM_ACTIONS, 64).tolist()
    steps = 0
    cpu0 = time.process_time()
    start = time.perf_counter()
    deadline = start + seconds
    while True:
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
        steps += len(actions)
        now = time.perf_counter()
        if now >= deadline:
            break
    cpu = time.process_time() - cpu0
    env.close()
    return steps, now - start, cpu


def _time_vector(k: int, seconds: float, seed: int) -> tuple[int, float, float]:
    from fusionrl.arena.env import VectorArena

    env = VectorArena(k, seed=seed)
    env.reset()
    actions = np.random.default_rng(seed).integers(0, world.NUM_ACTIONS, (32, k))
    steps = 0
    cpu0 = time.process_time()
    start = time.perf_counter()
    deadline = start + seconds
    while True:
        for a in actions:
            env.step(a)
        steps += k * len(actions)
        now = time.perf_counter()
        if now >= deadline:
            break
    cpu = time.process_time() - cpu0
    env.close()
    return steps, now - start, cpu


def bench_env(
    *,
    seconds: float = 2.0,
    vector_ks: Sequence[int] = (1, 16, 64),
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """One row per case: backend, num_envs, env_steps, wall_s, cpu_s, env_steps_per_s,
    env_steps_per_cpu_s, the floor and whether the CPU rate meets it."""
    cases: list[tuple[str, int, Callable[[], tuple[int, float, float]]]] = [
        ("pybullet", 1, lambda: _time_single("pybullet", seconds, seed)),
        ("vector-single", 1, lambda: _time_single("vector", seconds, seed)),
    ]
    for k in vector_ks:
        cases.append(("vector", k, lambda k=k: _time_vector(k, seconds, seed)))  # type: ignore[misc]
    rows = []
    for backend, k, run in cases:
        if progress:
            progress(f"bench env: {backend} K={k} for {seconds:.1f} s ...")
        steps, wall, cpu = run()
        floor = FLOORS_ENV_STEPS_PER_S.get((backend, k))
        cpu_rate = steps / max(cpu, 1e-9)
        rows.append(
            {
                "backend": backend,
                "num_envs": k,
                "env_steps": steps,
                "wall_s": round(wall, 4),
                "cpu_s": round(cpu, 4),
                "env_steps_per_s": round(steps / wall, 1),
                "env_steps_per_cpu_s": round(cpu_rate, 1),
                "floor_env_steps_per_s": floor,
                "meets_floor": None if floor is None else cpu_rate >= floor,
            }
        )
    return rows
