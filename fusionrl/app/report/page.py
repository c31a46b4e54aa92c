"""The report's page: every figure drawn, the tables and the claims in one markdown file, and
the same as ``results_summary.json``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Final

import numpy as np

from fusionrl.app.report.analysis import (
    TARGET_SEEDS,
    Analysis,
    coverage,
    interval_rows,
    interval_table,
    stratum_rows,
    stratum_table,
)
from fusionrl.app.report.claims import check_claims
from fusionrl.app.report.figures import (
    FIGURES,
    fig3_avg_max_q,
    fig4_returns,
    fig5_droppath,
    fig6_distance_cdf,
    fig_profiles,
    fig_training_curves,
)
from fusionrl.app.report.load import (
    Curve,
    Key,
    Seed,
    load_eval_seeds,
    load_q_curves,
    load_runs,
    load_seed_curves,
    order_keys,
    pool_seeds,
)
from fusionrl.app.report.stats import CONFIDENCE, N_BOOT
from fusionrl.app.report.tables import (
    markdown_table,
    reference_results,
    runs_table,
    summary_rows,
    time_to_quality_rows,
    time_to_quality_table,
)
from fusionrl.core.spec import POLICY_FILE
from fusionrl.evaluation import EvalError, EvalResult

__all__ = ["DISCUSSION", "STARTS", "find_starts", "records_starts", "write_report"]

# The hand-written discussion beside the page: the report links it and never writes it.
DISCUSSION = "results_discussion.md"


def write_report(
    evals_dir: str | Path,
    runs_dir: str | Path | None,
    out_dir: str | Path,
    *,
    name: str = "results.md",
    configs: str | Path | None = None,
) -> dict[str, Any]:
    """Draw the figures under ``out_dir/figures/`` and write ``out_dir/name`` (markdown) and
    ``out_dir/results_summary.json``; returns what was written. The references and the strata
    are computed on the starts the records ran on: the first of ``configs``, a ``starts.json``
    beside ``evals_dir`` (what ``fusion sweep --starts`` keeps) and the shipped configurations
    whose digest matches the records' (:func:`records_starts`)."""
    out = Path(out_dir)
    _check_one_page(out, name)
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    seeds = load_eval_seeds(evals_dir)
    evals = {k: pool_seeds(v) for k, v in seeds.items()}
    found = find_starts(seeds, configs, Path(evals_dir)) if seeds else None
    starts = None if found is None else found[0]
    analysis = Analysis(seeds, _strata(starts)) if seeds else None
    # Fig. 3 is the DQN phase (Eq. 2); a refine run's curve restarts at step 0 on another loss.
    curves = [
        c for c in (load_q_curves(runs_dir) if runs_dir is not None else []) if c.mode == "dqn"
    ]
    written: dict[str, str] = {}
    if curves:
        fig3_avg_max_q(curves, figdir / FIGURES["fig3"])
        written["fig3"] = str(figdir / FIGURES["fig3"])
    time_to = []
    if runs_dir is not None and (eval_curves := load_seed_curves(runs_dir)):
        fig_training_curves(eval_curves, figdir / FIGURES["curves"])
        written["curves"] = str(figdir / FIGURES["curves"])
        time_to = time_to_quality_rows(eval_curves)
    if analysis is not None:
        fig_profiles(analysis, figdir / FIGURES["profiles"])
        written["profiles"] = str(figdir / FIGURES["profiles"])
    if evals:
        for fig, fn in (
            ("fig4", fig4_returns),
            ("fig5", fig5_droppath),
            ("fig6", fig6_distance_cdf),
        ):
            if fn(evals, figdir / FIGURES[fig]):  # drawn from the rows it found, if any
                written[fig] = str(figdir / FIGURES[fig])
    rows = summary_rows(evals, reference_results(evals, starts) if starts is not None else None)
    claims = check_claims(analysis) if analysis is not None else []
    intervals = interval_rows(analysis) if analysis is not None else []
    by_stratum = stratum_rows(analysis) if analysis is not None else []
    missing = coverage(seeds)
    runs = load_runs(runs_dir)
    discussion = out / DISCUSSION if (out / DISCUSSION).is_file() else None
    page = _page(
        rows,
        claims,
        seeds,
        curves,
        written,
        runs,
        discussion,
        intervals=intervals,
        by_stratum=by_stratum,
        missing=missing,
        analysis=analysis,
        starts_from=None if found is None else (_shown(found[1]), len(found[0])),
        time_to=time_to,
        runs_dir=None if runs_dir is None else Path(runs_dir),
    )
    (out / name).write_text(page)
    summary = {
        "page": name,
        "rows": rows,
        "intervals": intervals,
        "claims": claims,
        "strata": by_stratum,
        "missing": missing,
        "figures": written,
        "curves": [c.label for c in curves],
        "runs": runs,
        "time_to_quality": time_to,
    }
    (out / "results_summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return {"markdown": str(out / name), **summary}


def _check_one_page(out: Path, name: str) -> None:
    """One page per folder: its figures and ``results_summary.json`` have fixed names, so a
    second page drawn into the same ``--out`` would overwrite the first one's."""
    try:
        other = json.loads((out / "results_summary.json").read_text()).get("page")
    except (OSError, json.JSONDecodeError, AttributeError):
        return  # no page there yet (or one that predates the record)
    if isinstance(other, str) and other != name and (out / other).is_file():
        raise EvalError(
            f"--out {out} holds the page {other}, whose figures/ and results_summary.json a "
            f"page --name {name} would overwrite: give it its own --out folder"
        )


STARTS: Final = "starts.json"  # a sweep's own starts, beside its evals/ (fusion sweep --starts)


def records_starts(
    seeds: dict[Key, dict[Seed, EvalResult]], configs: str | Path | None, evals_dir: Path
) -> np.ndarray | None:
    """The start configurations the records ran on: the first n rows of ``configs``, of
    ``evals_dir/../starts.json`` or of the shipped file, whichever of them (in that order)
    has the records' digest; None when none has it (the page then lacks references and
    strata, and says so)."""
    found = find_starts(seeds, configs, evals_dir)
    return None if found is None else found[0]


def find_starts(
    seeds: dict[Key, dict[Seed, EvalResult]], configs: str | Path | None, evals_dir: Path
) -> tuple[np.ndarray, Path] | None:
    """:func:`records_starts` with the file they were found in."""
    from fusionrl.evaluation import DEFAULT_CONFIGS, configs_digest, load_configs

    records = [r for v in seeds.values() for r in v.values()]
    n = int(records[0].meta.get("episodes") or len(records[0].returns))
    digests = {r.meta.get("configs_sha256") for r in records}
    candidates = [configs, evals_dir.parent / STARTS, DEFAULT_CONFIGS]
    for path in (Path(c) for c in candidates if c is not None):
        if not path.is_file():
            continue
        rows = load_configs(path)
        if n <= len(rows) and digests == {configs_digest(rows[:n])}:
            return rows[:n], path
    return None


def _shown(path: Path) -> str:
    """A starts file as the page names it: relative to this checkout where it lies in it."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _strata(starts: np.ndarray | None) -> np.ndarray | None:
    from fusionrl.app.report.strata import start_strata

    return start_strata(starts) if starts is not None else None


def _cell(text: str) -> str:
    return text.replace("|", "\\|")  # a bare pipe would split a markdown table cell


def _page(
    rows: list[dict[str, Any]],
    claims: list[dict[str, Any]],
    seeds: dict[Key, dict[Seed, EvalResult]],
    curves: list[Curve],
    written: dict[str, str],
    runs: list[dict[str, Any]],
    discussion: Path | None = None,
    *,
    intervals: list[dict[str, Any]],
    by_stratum: list[dict[str, Any]],
    missing: list[str],
    analysis: Analysis | None,
    starts_from: tuple[str, int] | None = None,
    time_to: list[dict[str, Any]] | None = None,
    runs_dir: Path | None = None,
) -> str:
    level = f"{100 * CONFIDENCE:.0f}%"
    parts = [
        "# Results (generated by `fusion report`)",
        "",
        (
            f"Greedy roll-outs from the {starts_from[1]} fixed start configurations of"
            f" `{starts_from[0]}` (paper Sec. V-B; the records' digest names them)"
            if starts_from is not None
            else "Greedy roll-outs from start configurations that none of the candidate files"
            " holds (the records' digest matches none: no references or strata below)"
        )
        + "; rebuilt from the evaluation records and training logs, so rerunning"
        " `fusion report` overwrites this page.",
        "",
        f"Every figure carries its {level} interval, [low, high]: a bootstrap of {N_BOOT:,}"
        " replicates that draws the training seeds with replacement and the starts with"
        " replacement within each stratum of starts (what the robot's lidar sees at the start,"
        " below), the same start draw for every model, so that every difference between two"
        " models is paired on the shared starts (`fusionrl/app/report/stats.py`). With one seed a"
        " model's interval is over the starts alone: it says how well the starts pin down"
        " that policy, not what another seed would train. IQM is the interquartile mean"
        " (the mean of the middle half of the episodes' returns; Agarwal et al. 2021).",
        "",
        *(
            [
                f"What these numbers mean, how they compare with the paper and what is doubtful:"
                f" [{discussion.name}]({discussion.name}) (hand-written, not regenerated).",
                "",
            ]
            if discussion is not None
            else []
        ),
        "## What is measured, and what is missing",
        "",
        f"A full reproduction is every model of Table I on the four sensor sets of Fig. 5,"
        f" {TARGET_SEEDS} training seeds each (`fusion sweep`).",
        "",
    ]
    parts += [f"- {line}" for line in missing] if missing else ["- Nothing is missing."]
    parts += [
        "",
        "## Table",
        "",
        interval_table(intervals) if intervals else "_No evaluation records found._",
        "",
        "## The paper's claims, checked",
        "",
        "Each claim is a paired comparison on the shared starts, with its fixed criterion."
        f" **holds**: the {level} interval clears the threshold; **does not hold**: it lies"
        " wholly on the other side; **undecided**: it spans the threshold.",
        "",
        "| claim | criterion | verdict | measured |",
        "| --- | --- | --- | --- |",
    ]
    parts += [
        f"| {_cell(c['claim'])} | {_cell(c['criterion'])} | **{c['verdict']}** "
        f"| {_cell(c['detail'])} |"
        for c in claims
    ]
    parts += ["", "## Where fusion should matter: what the robot's lidar sees at the start", ""]
    if by_stratum and analysis is not None:
        counts = {s: int(np.sum(analysis.strata == s)) for s in dict.fromkeys(analysis.strata)}
        parts += [
            "The paper fuses because the robot's own 180 degree lidar does not always see the"
            " can. Each start is *seen* (a beam of the robot's lidar ends on the can), *hidden*"
            " (the can is in the lidar's field of view but no beam ends on it: a housing"
            " shadows it, or it falls between two beams) or *behind* (outside the field of"
            " view), from the arena's own geometry and ray caster"
            " (`fusionrl/app/report/strata.py`):"
            f" {', '.join(f'{n} {s}' for s, n in counts.items())}. Each fused model with all"
            " sensors beside single on the same starts of each stratum:",
            "",
            stratum_table(by_stratum),
        ]
    else:
        parts += [
            "_Not measured: needs evaluations on the shipped starts (the strata are of those)._"
        ]
    parts += [
        "",
        "## Point figures beside the references",
        "",
        "Pooled over the seeds of each model. Beside the models, on the same starts: the"
        " scripted controller (it reads the true poses: what the task allows) and standing"
        " still (the start's reward every step). The normalised score is, per start, (return"
        " - random) / (scripted - random), median over the starts: 0 is random actions, 1 the"
        " scripted controller.",
        "",
        markdown_table(rows) if rows else "_No evaluation records found._",
    ]
    parts += ["", "## Training runs", ""]
    parts += [runs_table(runs) if runs else "_No run summaries found._"]
    if time_to:
        parts += [
            "",
            "### Time to quality",
            "",
            "The first evaluation at which each run's greedy policy gripped in at least half,"
            " and in at least 80%, of the evaluator's own starts (not the starts above): how"
            " many runs got there, the median [range] of the active wall time (the run's"
            " training, on the machine it ran on) and of the updates. A run exported before"
            " the wall time was kept counts by updates only.",
            "",
            time_to_quality_table(time_to),
        ]
    parts += ["", "## Figures", ""]
    captions = {
        "fig3": "Fig. 3: average max Q per minibatch during training"
        + (f" ({', '.join(dict.fromkeys(c.label for c in curves))})" if curves else ""),
        "curves": "Learning curves: grips and share within 10 cm on the evaluator's starts "
        f"(not the table's) during training, the mean over seeds with its {level} band",
        "profiles": "Performance profiles: the share of episodes whose return exceeds each "
        f"threshold, with its {level} band",
        "fig4": "Fig. 4: box plots of the returns per model (all sensors) and random",
        "fig5": "Fig. 5: late-acc and acc-dp, all sensors and robot only, beside single and random",
        "fig6": "Fig. 6: cumulative distribution of the final distance can to grip spot",
    }
    for fig in FIGURES:
        if fig in written:
            parts += [f"![{captions[fig]}](figures/{FIGURES[fig]})", "", f"*{captions[fig]}*", ""]
        else:
            parts += [f"*{captions[fig]}: no data.*", ""]
    parts += ["## Reproduce a row", "", "```sh"]
    for m, s in order_keys(seeds):
        for res in seeds[(m, s)].values():
            parts.append(reproduce_command(res, m, s, runs_dir))
    parts += ["```", ""]
    return "\n".join(parts)


def reproduce_command(res: EvalResult, model: str, sensors: str, runs_dir: Path | None) -> str:
    """The command that evaluates a record's row again: the one the record names, its weights
    replaced by the copy the results keep of that run (``runs_dir/<run>/policy.safetensors``,
    what ``fusion sweep`` keeps of late-acc), because the run folder the record was evaluated
    from does not outlive the session that trained it."""
    cmd = res.meta.get("command") or (
        f"fusion eval --weights {res.policy or model} --sensors {sensors} "
        f"--episodes {len(res.returns)}"
    )
    run, weights = res.meta.get("run"), res.meta.get("weights")
    if runs_dir is None or not isinstance(run, str) or not weights or Path(run).name != run:
        return cmd
    kept = runs_dir / run / POLICY_FILE
    if not kept.is_file():
        return cmd
    words = cmd.split(" ")
    return " ".join(
        str(kept) if i and words[i - 1] == "--weights" and w == weights else w
        for i, w in enumerate(words)
    )
