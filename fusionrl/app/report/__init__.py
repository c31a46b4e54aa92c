"""The results report: the paper's Figures 3 to 6 as PNG, a table, and a claim-by-claim check.

Inputs are files, so the report can be rebuilt at any time without rerunning anything:
evaluation records (``fusion eval --out``, one JSON per model and sensor set) and the training
logs under ``runs/`` (TensorBoard event files, or JSONL records with a learner step and
``avg_max_q``). Figures are drawn with matplotlib's Agg canvas, never pyplot's global state.

What each figure is (paper Sec. V):
- Fig. 3, the average max_a Q(s, a) per minibatch over training, one line per run.
- Fig. 4, box plots of the returns of the 100 roll-outs per model (all sensors) and random.
- Fig. 5, late-acc and acc-dp with all sensors and with the robot's alone, beside single, random.
- Fig. 6, the cumulative distribution of the final can-to-grip-spot distance.

Beside them (the standard of Agarwal et al. 2021): every figure with a 95% interval from a
bootstrap over training seeds and starts (:mod:`~fusionrl.app.report.stats`), the starts stratified
by what the robot's lidar sees (:mod:`~fusionrl.app.report.strata`), performance profiles, learning
curves with a band over seeds, and each claim's verdict (holds, does not hold, undecided).

One idea per module: :mod:`~fusionrl.app.report.load` (the inputs),
:mod:`~fusionrl.app.report.export` (a run cut down to what the report reads),
:mod:`~fusionrl.app.report.stats` (IQM, bootstrap, verdicts), :mod:`~fusionrl.app.report.strata`,
:mod:`~fusionrl.app.report.analysis` (the figures with their intervals),
:mod:`~fusionrl.app.report.tables`, :mod:`~fusionrl.app.report.claims`,
:mod:`~fusionrl.app.report.figures` and :mod:`~fusionrl.app.report.page` (``write_report``). The
names below are importable from ``fusionrl.app.report`` itself.
"""

from __future__ import annotations

from fusionrl.app.report.analysis import Analysis, coverage, interval_rows, stratum_rows
from fusionrl.app.report.claims import check_claims
from fusionrl.app.report.export import export_run
from fusionrl.app.report.figures import FIGURES
from fusionrl.app.report.load import (
    MODEL_ORDER,
    Curve,
    load_eval_curves,
    load_eval_seeds,
    load_evals,
    load_q_curves,
    load_runs,
    load_seed_curves,
    pool_seeds,
)
from fusionrl.app.report.page import DISCUSSION, write_report
from fusionrl.app.report.tables import markdown_table, reference_results, summary_rows

__all__ = [
    "Analysis",
    "coverage",
    "interval_rows",
    "load_eval_seeds",
    "load_seed_curves",
    "pool_seeds",
    "stratum_rows",
    "DISCUSSION",
    "FIGURES",
    "MODEL_ORDER",
    "Curve",
    "check_claims",
    "export_run",
    "load_eval_curves",
    "load_evals",
    "load_q_curves",
    "load_runs",
    "markdown_table",
    "reference_results",
    "summary_rows",
    "write_report",
]
