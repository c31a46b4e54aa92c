"""How fast the bearing pre-training (``learner.pretrain_bearing_updates``) teaches the trunk
where the can is: the held-out read-out of the can's side on behind states
(``fusionrl.app.readout.side_readout``, as ``fusion readout``) every ``--every`` steps, for one
pre-training setting (Adam's learning rate, the batch), with its time.

A screen of the pre-training alone, before any DQN update: the recipe's pre-training is 10,000
steps at 1e-3 on 256 rows (187 s of a 591 s run, docs/learning.md), and 5,000 of them lost grips.

    python scripts/pretrain_pace.py --lr 1e-3 --batch 256 --steps 10000 --seed 0 --out X.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from fusionrl.app.readout import side_readout
from fusionrl.core.config import LearnerConfig
from fusionrl.learner.pretrain import pretrain_bearing, privileged_states
from fusionrl.learner.step import Learner


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--architecture", default="late-acc")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--steps", type=int, default=10_000)
    ap.add_argument("--every", type=int, default=1_000, help="read out every this many steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--swap", type=float, default=0.5, help="learner.corner_swap_p (recipe 0.5)")
    ap.add_argument("--states", type=int, default=100_000)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    if args.every <= 0 or args.steps <= 0 or args.every % 500:
        ap.error("--steps and --every must be > 0, --every a multiple of 500")

    torch.set_num_threads(1)  # as the learner runs
    torch.manual_seed(args.seed)
    cfg = LearnerConfig(
        architecture=args.architecture,
        aux_weight=10.0,
        corner_swap_p=args.swap,
        pretrain_bearing_updates=args.steps,
        threads=1,
    )
    learner = Learner(cfg, seed=args.seed)
    states = privileged_states(args.states, seed=args.seed + 70_000)
    rows: list[dict[str, float]] = []
    train_s = 0.0
    t_last = time.monotonic()

    def progress(step: int, metrics: dict[str, float]) -> None:
        nonlocal train_s, t_last
        train_s += time.monotonic() - t_last
        if step % args.every == 0 or step == args.steps:
            r = side_readout(learner.state.online)
            learner.state.online.train()
            rows.append(
                {
                    "step": step,
                    "seconds": round(train_s, 1),
                    "train_side_acc": round(metrics["side_acc"], 4),
                    "readout": round(r.accuracy, 4),
                    "readout_without_corners": round(r.accuracy_without_corners, 4),
                }
            )
            print(json.dumps(rows[-1]), flush=True)
        t_last = time.monotonic()

    pretrain_bearing(
        learner,
        states,
        updates=args.steps,
        batch_size=args.batch,
        lr=args.lr,
        seed=args.seed,
        progress=progress,
    )
    record = {
        "architecture": args.architecture,
        "lr": args.lr,
        "batch": args.batch,
        "swap": args.swap,
        "seed": args.seed,
        "states": args.states,
        "ms_per_step": round(1000 * train_s / args.steps, 2),
        "curve": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
