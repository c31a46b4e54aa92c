"""Deadline rules replayed on recorded tick traces: how the choice of robot.deadline_worth and
of the warm-up was made.

    .venv/bin/python scripts/deadline_rules.py results/robot/latency/traces/choosing/*.jsonl

For each trace (written by the policy node with --set robot.trace_path=FILE) it replays the
same arrivals through each rule (fusionrl.robot.trace.replay, no warm-up ticks left out: a run pays
its warm-up once, and a 30-start run's p99 counts it) and prints the decision time after the tick's
opening, p50 / p99 / max in ms, the ticks past 20 ms and the late scans per lidar. A tick with a
scan captured before its opening (the plant's off-grid capture after a slow reset, fixed in
fusionrl.robot.plant.first_grid_tick) is left out, as the fixed plant no longer makes it.
docs/robot.md ("Where the tail came from") quotes it.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from fusionrl.robot.deadline import LinkDeadlines
from fusionrl.robot.trace import read_trace, replay_trace

RULES: dict[str, dict[str, Any]] = {
    "q0.99, warm-up 10": {"worth": 0.0, "warmup": 10},  # the rule the traces were recorded with
    "q0.99, warm-up 3": {"worth": 0.0, "warmup": 3},
    "worth 0.1, warm-up 10": {"worth": 0.1, "warmup": 10},
    "worth 0.2, warm-up 10": {"worth": 0.2, "warmup": 10},
    "worth 0.1, warm-up 3": {"worth": 0.1, "warmup": 3},
    "worth 0.2, warm-up 3": {"worth": 0.2, "warmup": 3},
    "worth 0.3, warm-up 3": {"worth": 0.3, "warmup": 3},
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("traces", nargs="+", type=Path)
    args = parser.parse_args()
    for path in args.traces:
        head, ticks = read_trace(path)
        off_grid = [r for r in ticks if any(a is not None and a < -0.005 for a in r.arrivals)]
        ticks = [r for r in ticks if r not in off_grid]
        print(f"{path.name}: {len(ticks)} ticks ({len(off_grid)} off the grid left out)")
        for name, kw in RULES.items():
            rule = {"tick_s": head["tick_s"], "wait_s": head["wait_s"], **kw}
            out = replay_trace(ticks, lambda rule=rule: LinkDeadlines(**rule), settle_ticks=0)
            d = 1000 * np.asarray(out.decided_s)
            print(
                f"  {name:<22} {np.quantile(d, 0.5):5.1f} / {np.quantile(d, 0.99):5.1f} / "
                f"{d.max():5.1f} ms, {int((d > 20).sum()):3d} past 20 ms, late {out.late}"
            )


if __name__ == "__main__":
    main()
