"""Where a greedy policy fails: hovering at the grip spot, or stuck far from it.

    .venv/bin/python scripts/grip_diagnosis.py results/late-acc.safetensors --starts 200

Rolls the policy out from fresh start configurations (not the shipped 100), recording each
step's distance from the can to the grip spot, and prints per kind of episode:
- within 10 cm at the end without a grip: how many were inside the grip tolerance at some step,
  how many steps they spent there without gripping, how many grips they tried;
- farther than 10 cm at the end: how many, and their collisions per episode.
docs/learning.md quotes it.
"""

from __future__ import annotations

import argparse

import numpy as np

from fusionrl.arena import VectorArena
from fusionrl.arena.world import GRIP
from fusionrl.core.config import ArenaConfig
from fusionrl.evaluation import WITHIN_M, draw_configs, resolve_policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("weights")
    parser.add_argument("--starts", type=int, default=200)
    parser.add_argument("--seed", type=int, default=555)
    args = parser.parse_args()
    configs = draw_configs(args.starts, seed=args.seed)
    act, _ = resolve_policy(args.weights, device="cpu", seed=0)
    cfg = ArenaConfig()
    n = len(configs)
    env = VectorArena(n, config=cfg, seed=0)
    obs, info = env.reset(
        seed=0, options={"robot": configs[:, :3].copy(), "can": configs[:, 3:].copy()}
    )
    done = np.zeros(n, bool)
    success = np.zeros(n, bool)
    final = np.zeros(n)
    inside = np.zeros(n, int)  # steps inside the grip tolerance without gripping
    grips = np.zeros(n, int)
    collisions = np.zeros(n, int)
    for _ in range(cfg.max_episode_steps):
        scans = np.asarray(obs["scans"], np.float32)
        a = np.asarray(act(scans, obs["present"])).astype(np.int64).reshape(n)
        obs, _r, terminated, truncated, info = env.step(a)
        live = ~done
        d = np.asarray(info["distance"])
        inside[live] += (d[live] <= cfg.grip_tolerance_m) & (a[live] != GRIP)
        grips[live] += a[live] == GRIP
        collisions[live] += np.asarray(info["collision"])[live]
        ended = live & (np.asarray(terminated) | np.asarray(truncated))
        final[ended] = d[ended]
        success[ended] = np.asarray(terminated)[ended]
        done |= ended
        if done.all():
            break
    env.close()
    within = final <= WITHIN_M
    missed = within & ~success
    hovered = missed & (inside > 0)
    far = ~within
    print(f"{args.weights} on {n} starts of seed {args.seed}:")
    print(f"  grips {success.mean():.0%}, within {WITHIN_M * 100:.0f} cm {within.mean():.0%}")
    print(
        f"  within without a grip: {int(missed.sum())}; inside the tolerance at some step: "
        f"{int(hovered.sum())}, for {inside[hovered].mean() if hovered.any() else 0:.1f} steps "
        f"on average; grips tried {grips[missed].mean() if missed.any() else 0:.1f} per episode; "
        f"ending under the tolerance {int((final[missed] <= cfg.grip_tolerance_m).sum())}"
    )
    print(
        f"  farther than {WITHIN_M * 100:.0f} cm: {int(far.sum())}, "
        f"{collisions[far].mean() if far.any() else 0:.1f} collisions per episode"
    )


if __name__ == "__main__":
    main()
