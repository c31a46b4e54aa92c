"""One recorded episode: play a policy in one arena and write a GIF and a PNG of it.

``fusion render`` and the run summary of ``fusion train`` call :func:`record_episode`; the
drawing itself is :mod:`fusionrl.arena.render`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fusionrl.arena import world
from fusionrl.arena.env import SearchPickEnv
from fusionrl.arena.render import write_gif, write_png


def record_episode(
    policy: Callable[[dict[str, Any]], int] | None,
    out_dir: str | Path,
    *,
    backend: str | None = None,
    config: Any = None,
    seed: int = 0,
    start: Any = None,
) -> dict[str, Any]:
    """Play one episode and write ``out_dir/episode.gif`` and ``out_dir/episode.png``.

    ``policy`` maps an observation to an action; ``None`` acts uniformly at random (seeded). A
    policy with a ``feedback(collision, success)`` method (a rule that must know what the arena
    did, fusionrl.models.policy.GreedyPolicy) is told after every step. ``start``: a start
    configuration (robot x, y, yaw, can x, y; fusionrl.evaluation.starts), else the arena's own
    draw from ``seed``. Returns where the files went and how the episode ended.
    """
    env = SearchPickEnv(backend=backend, config=config, render_mode="rgb_array")
    if policy is None:
        rng = np.random.default_rng(seed)

        def policy(_obs: dict[str, Any]) -> int:
            return int(rng.integers(world.NUM_ACTIONS))

    options = None
    if start is not None:
        row = np.asarray(start, dtype=np.float64).reshape(5)
        options = {"robot": row[:3].copy(), "can": row[3:].copy()}
    feedback = getattr(policy, "feedback", None)
    try:
        obs, info = env.reset(seed=seed, options=options)
        frames = [env.render()]
        ret, steps = 0.0, 0
        while True:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            if feedback is not None:
                feedback(np.asarray([info["collision"]], bool), np.asarray([info["success"]], bool))
            ret += float(reward)
            steps += 1
            frames.append(env.render())
            if terminated or truncated:
                break
    finally:
        env.close()
    shown = [np.asarray(f) for f in frames if f is not None]
    out = Path(out_dir)
    return {
        "gif": str(write_gif(shown, out / "episode.gif")),
        "png": str(write_png(shown[-1], out / "episode.png")),
        "steps": steps,
        "return": ret,
        "success": bool(info["success"]),
        "distance_m": float(info["distance"]),
    }


def greedy_policy(weights_path: str | Path) -> Callable[[dict[str, Any]], int]:
    """obs -> argmax_a Q(obs, a) of a weights file (fusionrl.models.weights)."""
    from fusionrl.models import weights as weights_io
    from fusionrl.models.policy import greedy

    batch_act = greedy(weights_io.build(weights_io.load(weights_path)))

    def act(obs: dict[str, Any]) -> int:
        return int(batch_act(obs["scans"][None], np.asarray(obs["present"])[None])[0])

    return act
