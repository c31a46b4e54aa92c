"""``fusion sweep``: train and evaluate a set of models x seeds, resumably, into one results folder.

Each (model, seed) is one job: ``fusion train --seed N`` (``acc-dp``: ``fusion refine --seed N``
from the delivered weights of the ``late-acc`` job of the same seed), then ``fusion eval`` on the
four sensor sets, then the run cut down to what the report reads
(``fusionrl.app.report.export_run``). The layout under ``--out``::

    runs/<model>-s<seed>/                  summary.json, config.toml, scalars.jsonl (exported)
                                           and policy.safetensors, the delivered weights
    evals/<model>__s<seed>__<sensors>.json the evaluation records (``train_seed`` = seed)
    evals/random__all.json                 the random baseline on the same starts
    starts.json                            the starts, where --starts gave them (else the
                                           shipped ones)
    sweep.json                             the plan and each job's state, wall and CPU time

so that ``fusion report --evals OUT/evals --runs OUT/runs`` draws the page from it alone. Full run
folders (checkpoints, logs) stay under ``--work``; every run's delivered weights are kept with the
results too, because the work folder is not committed: a later sitting, on another checkout, must
still refine acc-dp from its late-acc teacher, and ``fusion eval --weights OUT`` evaluates every
row under another action rule or input (sweeps before 2026-12-25 kept late-acc's alone).
A late-acc found complete in the results whose weights are in neither place, while acc-dp of its
seed still has to be refined, is trained again (its results replaced) rather than left unrefinable.

Resuming: a job whose exported ``summary.json`` records a finished run and whose evaluation
records all exist is skipped; a run that started and did not finish is continued with
``--resume`` (the learner from its newest checkpoint); a finished run without its records is
only evaluated and exported. A sweep stopped at any point (Ctrl-C, the end of a session) is
continued by running the same command again.

Three parts: :mod:`.plan` (the options, the jobs, their states and commands), :mod:`.run` (the
processes, ``plan.jobs`` at a time) and :mod:`.progress` (the state printed and kept in
``sweep.json``); ``fusion sweep`` itself is :mod:`fusionrl.app.sweep_cli`.
"""

from __future__ import annotations

from fusionrl.app.sweep.plan import (
    CORES_PER_RUN,
    SENSOR_SETS,
    STARTS,
    Job,
    KeptPolicy,
    SweepError,
    SweepPlan,
    check_recipe,
    check_starts,
    default_jobs,
    eval_argv,
    job_state,
    kept_policies,
    parse_models,
    parse_seeds,
    plan_jobs,
    planned_state,
    train_argv,
)
from fusionrl.app.sweep.run import Execute, execute_process, run_sweep

__all__ = [
    "CORES_PER_RUN",
    "SENSOR_SETS",
    "STARTS",
    "Execute",
    "Job",
    "KeptPolicy",
    "SweepError",
    "SweepPlan",
    "check_recipe",
    "check_starts",
    "default_jobs",
    "eval_argv",
    "execute_process",
    "job_state",
    "kept_policies",
    "parse_models",
    "parse_seeds",
    "plan_jobs",
    "planned_state",
    "run_sweep",
    "train_argv",
]
