"""Grips by stratum of the starts, per recipe, with 95% intervals over training seeds and
starts, and paired differences between recipes (docs/learning.md, "Fusion that fuses").

    python scripts/behind_grips.py --starts STARTS.json \\
        --recipe base=EVALS_A --recipe aux=EVALS_B --pair aux-base [--json OUT.json]

Each EVALS folder holds `fusion eval --weights RESULTS --out-dir D` records (D/evals/*.json,
one per training seed, every record of one row name). The bootstrap is the report's
(`fusionrl.app.report.stats.Bootstrap`): one draw of the starts shared by every recipe (paired
on the starts), stratified by what the robot's lidar sees, one draw of seeds per recipe.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from fusionrl.app.report.stats import Bootstrap, _mean
from fusionrl.app.report.strata import start_strata
from fusionrl.evaluation import EvalResult, configs_digest, load_configs


def _grips(folder: Path, digest: str) -> np.ndarray:
    rows = []
    for path in sorted((folder / "evals").glob("*.json")):
        res = EvalResult.from_dict(json.loads(path.read_text()))
        if res.meta.get("configs_sha256") != digest:
            raise SystemExit(f"{path}: evaluated on other starts than --starts")
        rows.append(res.successes.astype(np.float64))
    if not rows:
        raise SystemExit(f"{folder}: no evals/*.json")
    return np.stack(rows)  # (seeds, starts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--starts", type=Path, required=True)
    ap.add_argument("--recipe", action="append", required=True, help="NAME=EVALS_FOLDER")
    ap.add_argument("--pair", action="append", default=[], help="A-B: A minus B")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    configs = load_configs(args.starts)
    strata = start_strata(configs)
    digest = configs_digest(configs)
    grips = {}
    for spec in args.recipe:
        name, _, folder = spec.partition("=")
        grips[name] = _grips(Path(folder), digest)
    out: dict[str, object] = {"starts": str(args.starts), "strata": {}}
    for stratum in ("all", "behind", "seen"):
        keep = np.ones(len(strata), bool) if stratum == "all" else strata == stratum
        if not keep.any():
            continue
        boot = Bootstrap(strata[keep], seed=0)
        row: dict[str, object] = {"starts": int(keep.sum())}
        for name, g in grips.items():
            iv = boot.estimate(name, g[:, keep], _mean)
            row[name] = {
                "grips": iv.point,
                "low": iv.lo,
                "high": iv.hi,
                "seeds": len(g),
                "per_seed": [float(x) for x in g[:, keep].mean(1)],
            }
        for pair in args.pair:
            a, _, b = pair.partition("-")
            ga, gb = grips[a][:, keep], grips[b][:, keep]
            diff = boot.replicates(a, ga, _mean) - boot.replicates(b, gb, _mean)
            point = float(ga.mean() - gb.mean())
            low, high = np.quantile(diff, [0.025, 0.975])
            row[pair] = {"difference": point, "low": float(low), "high": float(high)}
        out["strata"][stratum] = row  # type: ignore[index]
        cells = [
            f"{n} {row[n]['grips']:.1%} [{row[n]['low']:.1%}, {row[n]['high']:.1%}]"  # type: ignore[index]
            for n in grips
        ]
        pairs = [
            f"{p} {row[p]['difference']:+.1%} [{row[p]['low']:+.1%}, {row[p]['high']:+.1%}]"  # type: ignore[index]
            for p in args.pair
        ]
        print(f"{stratum} ({row['starts']} starts): " + "; ".join(cells + pairs))
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
