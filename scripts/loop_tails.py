"""The last steps of every failed episode, action by action, a blocked one marked with *
(docs/learning.md, "Fusion that fuses, third screen": what the loops under the no-undo rule are).

    python scripts/loop_tails.py --weights W.safetensors --starts STARTS.json \\
        [--rule no-undo] [--last 10]

It rolls out the policy from every start on the vector arena (faults off), as `fusion eval`
does, and prints the failed episodes' last ``--last`` actions, then how many of them end in one
blocked move repeated over those steps.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fusionrl.arena import VectorArena
from fusionrl.core.config import ArenaConfig
from fusionrl.core.spec import ACTIONS
from fusionrl.evaluation import load_configs
from fusionrl.evaluation.policies import resolve_policy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", type=Path, required=True)
    ap.add_argument("--starts", type=Path, required=True)
    ap.add_argument("--rule", default="no-undo")
    ap.add_argument("--last", type=int, default=10)
    args = ap.parse_args()
    configs = load_configs(args.starts)
    n = len(configs)
    act, _ = resolve_policy(str(args.weights), rule=args.rule)
    cfg = ArenaConfig().fault_free()
    env = VectorArena(n, config=cfg, seed=0)
    steps: list[list[tuple[str, bool]]] = [[] for _ in range(n)]
    done = np.zeros(n, dtype=bool)
    feedback = getattr(act, "feedback", None)  # a rule that must know (no-loop)
    gripped = np.zeros(n, dtype=bool)
    try:
        obs, _ = env.reset(
            seed=0, options={"robot": configs[:, :3].copy(), "can": configs[:, 3:].copy()}
        )
        for _ in range(cfg.max_episode_steps):
            scans = np.asarray(obs["scans"], dtype=np.float32)
            actions = np.asarray(act(scans, obs["present"])).astype(np.int64).reshape(n)
            obs, _, terminated, truncated, info = env.step(actions)
            if feedback is not None:
                feedback(np.asarray(info["collision"], bool), np.asarray(info["success"], bool))
            for i in np.flatnonzero(~done):
                steps[i].append((ACTIONS[actions[i]], bool(info["collision"][i])))
            ended = np.asarray(terminated, bool) | np.asarray(truncated, bool)
            gripped |= ~done & np.asarray(info.get("success", terminated), bool)
            done |= ended
            if done.all():
                break
    finally:
        env.close()
    repeated = 0
    failed = np.flatnonzero(~gripped)
    for i in failed:
        tail = steps[i][-args.last :]
        names = {a for a, _ in tail}
        repeated += len(names) == 1 and all(hit for _, hit in tail)
        print(i, " ".join(f"{a}{'*' if hit else ''}" for a, hit in tail))
    print(
        f"{len(failed)} of {n} episodes failed; {repeated} end in one blocked move repeated "
        f"over their last {args.last} steps"
    )


if __name__ == "__main__":
    main()
