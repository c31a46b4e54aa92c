"""A screen of an action rule that is not in the package yet (docs/learning.md, "Fusion that
fuses, third screen"): today's ``no-undo`` beside ``carried+no-repeat``, which bans the undo of
the last move *carried out* (a blocked move did not happen) and repeating a move that was just
blocked or a grip that just failed (either leaves the pose, and the observation, unchanged).

    python scripts/rule_screen.py --weights 'runs/late-acc-s{s}/policy.safetensors' \\
        --seeds 0 1 2 --starts results/research/fusion-aux/starts.json

Prints grips on all starts and on the behind starts per seed and rule (vector arena, faults off).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fusionrl.app.report.strata import start_strata
from fusionrl.arena import VectorArena
from fusionrl.core.config import ArenaConfig
from fusionrl.core.spec import ACTIONS, UNDOES
from fusionrl.evaluation import load_configs
from fusionrl.models import weights
from fusionrl.models.policy import q_values

GRIP = ACTIONS.index("grip")
UNDO = np.array([-1 if u is None else u for u in UNDOES], dtype=np.int64)
RULES = ("no-undo", "carried+no-repeat")


def roll_out(net: object, configs: np.ndarray, rule: str) -> np.ndarray:
    """(N,) bool: gripped, every start's episode under ``rule``."""
    n = len(configs)
    cfg = ArenaConfig().fault_free()
    env = VectorArena(n, config=cfg, seed=0)
    last_chosen = np.full(n, -1)
    last_moved = np.full(n, -1)  # the last move carried out (not blocked, not a grip)
    blocked = np.zeros(n, dtype=bool)
    done = np.zeros(n, dtype=bool)
    gripped = np.zeros(n, dtype=bool)
    rows = np.arange(n)
    try:
        obs, _ = env.reset(
            seed=0, options={"robot": configs[:, :3].copy(), "can": configs[:, 3:].copy()}
        )
        for _ in range(cfg.max_episode_steps):
            scans = np.asarray(obs["scans"], dtype=np.float32)
            q = q_values(net, scans, obs["present"]).astype(np.float64)  # type: ignore[arg-type]
            undo_of = last_chosen if rule == "no-undo" else last_moved
            ban = np.where(undo_of >= 0, UNDO[np.clip(undo_of, 0, None)], -1)
            q[rows[ban >= 0], ban[ban >= 0]] = -np.inf
            if rule == "carried+no-repeat":
                q[rows[blocked], last_chosen[blocked]] = -np.inf
            actions = q.argmax(axis=1)
            obs, _, terminated, truncated, info = env.step(actions)
            success = np.asarray(info["success"], dtype=bool)
            blocked = np.asarray(info["collision"], dtype=bool) | ((actions == GRIP) & ~success)
            moved = ~blocked & (actions != GRIP)
            last_moved = np.where(moved, actions, last_moved)
            last_chosen = actions
            gripped |= ~done & success
            done |= np.asarray(terminated, dtype=bool) | np.asarray(truncated, dtype=bool)
            if done.all():
                break
    finally:
        env.close()
    return gripped


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", required=True, help="a path with {s} for the seed")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--starts", type=Path, required=True)
    args = ap.parse_args()
    configs = load_configs(args.starts)
    behind = np.asarray(start_strata(configs)) == "behind"
    for seed in args.seeds:
        net = weights.build(weights.load(args.weights.format(s=seed)))
        for rule in RULES:
            ok = roll_out(net, configs, rule)
            print(
                f"seed {seed} {rule:<18} all {100 * ok.mean():5.1f}%  "
                f"behind {100 * ok[behind].mean():5.1f}%",
                flush=True,
            )


if __name__ == "__main__":
    main()
