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

One idea per module: :mod:`~app.report.load` (the inputs), :mod:`~app.report.export` (a run
cut down to what the report reads), :mod:`~app.report.tables`, :mod:`~app.report.claims`,
:mod:`~app.report.figures` and :mod:`~app.report.page` (``write_report``). The names below are
importable from ``app.report`` itself.
"""

from __future__ import annotations

from app.report.claims import check_claims
from app.report.export import export_run
from app.report.figures import FIGURES
from app.report.load import (
    MODEL_ORDER,
    Curve,
    load_eval_curves,
    load_evals,
    load_q_curves,
    load_runs,
)
from app.report.page import DISCUSSION, write_report
from app.report.tables import markdown_table, reference_results, summary_rows

__all__ = [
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
