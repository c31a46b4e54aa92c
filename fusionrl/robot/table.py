"""``fusion robot table``: policies x link conditions through the whole robot side (the paper's
Fig. 5 measured the way a robot meets it), one ``fusion robot`` run per cell.

Each cell is a full run (router, nodes, policy, plant: real processes over zenoh), by default in
lock-step mode so that it is fast and does not depend on the machine's load; its record goes to
``<out_dir>/<policy>__<condition>.json`` (an existing record is kept, so a stopped table
resumes) and the table, in markdown, to ``<out_dir>/table.md``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from fusionrl.robot.launch import run_robot

__all__ = ["CONDITIONS", "render_table", "run_table", "table_cells"]

# name -> (what it is, the link options of every corner lidar)
CONDITIONS: dict[str, tuple[str, list[str]]] = {
    "none": ("no loss", []),
    "loss-10": ("10% independent loss", ["--loss", "corners=0.1"]),
    "loss-30": ("30% independent loss", ["--loss", "corners=0.3"]),
    "loss-60": ("60% independent loss", ["--loss", "corners=0.6"]),
    "bursty-33": (
        "bursty: Gilbert-Elliott, enter 0.1 / leave 0.2 per scan (33% lost, mean burst 0.5 s)",
        ["--burst", "corners=0.1:0.2"],
    ),
    "outage-3s": (
        "outages of 3 s, on average 7 s apart (30% of the time)",
        ["--outage", "corners=7:3"],
    ),
    "delay-30ms": (
        "delay 30 ms + exponential jitter of mean 20 ms (37% later than the 50 ms window)",
        ["--delay", "corners=0.03", "--jitter", "corners=0.02"],
    ),
}


def run_table(
    *,
    weights: list[Path],
    conditions: list[str],
    episodes: int | None,
    out_dir: Path,
    lockstep: bool = True,
    seed: int = 0,
    log_dir: Path,
) -> Path:
    """Run every (policy, condition) cell not yet recorded; write and return table.md."""
    out_dir.mkdir(parents=True, exist_ok=True)
    for path in weights:
        for cond in conditions:
            dest = out_dir / f"{path.stem}__{cond}.json"
            if dest.exists():
                continue
            common = ["--lockstep" if lockstep else "--realtime", "--seed", str(seed)]
            common += CONDITIONS[cond][1]
            plant = ["--out", str(dest), "--label", path.stem]
            if episodes is not None:
                plant += ["--episodes", str(episodes)]
            rc = run_robot(
                common=common,
                weights=str(path),
                plant_args=plant,
                connect=None,
                log_dir=log_dir / f"{path.stem}__{cond}",
            )
            if rc != 0:
                raise RuntimeError(
                    f"{path.stem} under {cond}: the plant exited with {rc} (its processes' "
                    f"output: {log_dir / f'{path.stem}__{cond}'})"
                )
    table = out_dir / "table.md"
    table.write_text(render_table(out_dir, [p.stem for p in weights], conditions))
    return table


def _load(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.exists() else None


def table_cells(out_dir: Path, policies: list[str], conditions: list[str]) -> dict[str, Any]:
    """The table as data (what ``fusion robot table --json`` prints, and what
    :func:`render_table` writes): per condition, each policy's summary from its record (None
    where there is none yet) and the corners' share of ticks present in the last policy's
    record of that row, and the starts per cell."""
    rows = []
    starts: set[int] = set()
    for cond in conditions:
        cells: dict[str, dict[str, Any] | None] = {}
        present = None
        for name in policies:
            dest = out_dir / f"{name}__{cond}.json"
            rec = _load(dest)
            if rec is None:
                cells[name] = None
                continue
            s = rec["summary"]
            cells[name] = {
                "success_rate": s["success_rate"],
                "within_10cm": s["within_10cm"],
                "median_return": s["median_return"],
                "episodes": int(s["episodes"]),
                "record": str(dest),
            }
            starts.add(int(s["episodes"]))
            present = list(rec["robot"]["present_share"][1:])
        rows.append(
            {
                "condition": cond,
                "link": CONDITIONS[cond][0],
                "cells": cells,
                "corners_present": present,
            }
        )
    return {"policies": policies, "rows": rows, "starts_per_cell": sorted(starts)}


def render_table(out_dir: Path, policies: list[str], conditions: list[str]) -> str:
    """Markdown: one row per condition, for each policy success / within 10 cm / median return,
    and the corners' measured share of ticks present."""
    data = table_cells(out_dir, policies, conditions)
    head = "| corner link | " + " | ".join(policies) + " | corners present |"
    lines = [
        "Each cell: success rate / share within 10 cm / median return.",
        "",
        head,
        "|" + " --- |" * (len(policies) + 2),
    ]
    for row in data["rows"]:
        cells = [
            "-"
            if (c := row["cells"][name]) is None
            else f"{c['success_rate']:.0%} / {c['within_10cm']:.0%} / {c['median_return']:.2f}"
            for name in policies
        ]
        share = row["corners_present"]
        present = "-" if share is None else f"{share[0]:.0%}, {share[1]:.0%}"
        lines.append(f"| {row['link']} | " + " | ".join(cells) + f" | {present} |")
    n = data["starts_per_cell"]
    lines += ["", f"Starts per cell: {', '.join(str(x) for x in n)}."]
    return "\n".join(lines) + "\n"


def crosscheck(weights: Path, *, loss: float, seeds: int) -> list[dict[str, float]]:
    """The robot side's independent-loss cells, without it: ``fusion eval``'s batched rollout
    (fusionrl.evaluation.evaluate) with each corner's scan dropped per step with probability
    ``loss`` (zeros, present False), one summary per seed. Another implementation of the same
    fault, so it checks the pipeline, and its seeds show the spread of a cell. Greedy (argmax,
    ties to the lowest action); a network that reads the previous action gets each row's own
    choice of the step before, none at the first, as the robot's policy feeds its own."""
    import numpy as np

    from fusionrl.evaluation import evaluate, load_configs
    from fusionrl.models.policy import greedy
    from fusionrl.models.weights import build, load

    net = build(load(weights))
    out = []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        # a rollout, not single steps: every call is the next step of every episode (they all
        # start together), so the greedy policy's per-row memory of its last choice is the
        # previous action input of a network that reads one (none for a Table I network); a
        # fresh one per seed
        choose = greedy(net)

        def act(
            scans: np.ndarray, present: np.ndarray, rng: Any = rng, choose: Any = choose
        ) -> np.ndarray:
            present = present.copy()
            present[:, 1:] &= rng.random((len(scans), 2)) >= loss
            return choose(scans * present[:, :, None], present)

        out.append(evaluate(act, configs=load_configs()).summary())
    return out
