"""The sweep's plan: its options parsed, its jobs (one model and seed each), each job's state
from the files it left, and the ``fusion`` commands that train and evaluate it."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from fusionrl.core.command import fusion_argv
from fusionrl.core.spec import ALL_ARCHITECTURES, ARCHITECTURES, POLICY_FILE, SENSOR_SETS
from fusionrl.core.summary import SUMMARY_FILE, read_summary

__all__ = [
    "CORES_PER_RUN",
    "FINISHED",
    "RECIPE_OPTIONS",
    "SENSOR_SETS",
    "STARTS",
    "Job",
    "KeptPolicy",
    "SweepError",
    "SweepPlan",
    "check_recipe",
    "check_starts",
    "default_jobs",
    "eval_argv",
    "job_state",
    "kept_policies",
    "parse_models",
    "parse_seeds",
    "plan_doc",
    "plan_jobs",
    "planned_state",
    "preset_digest",
    "teacher_weights",
    "train_argv",
    "trained",
]

# A local run (2 actors, a learner, a replay) keeps about two cores busy: docs/experiments.md.
CORES_PER_RUN: Final = 2
FINISHED: Final = ("budget", "wall-limit")  # how a run that needs no more training ended
STARTS: Final = "starts.json"  # the sweep's own starts, where the report looks for them


class SweepError(ValueError):
    """A bad sweep option; the message names it."""


def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` -> 0..4, ``"0,2,7"``, ``"3"``; non-negative, each once, in order."""
    seeds: list[int] = []
    try:
        for part in (p.strip() for p in text.split(",")):
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if lo > hi:
                    raise ValueError(part)
                seeds += range(lo, hi + 1)
            else:
                seeds.append(int(part))
    except ValueError as exc:
        raise SweepError(f"--seeds {text!r}: expected N, A-B or a comma-separated list") from exc
    if any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds) or not seeds:
        raise SweepError(f"--seeds {text!r}: non-negative seeds, each once")
    return seeds


def parse_models(text: str) -> list[str]:
    """Comma-separated architectures (Table I's, or a variant such as late-acc-prev), or ``all``
    (Table I's seven); in Table I's order, the variants after."""
    names = [m.strip() for m in text.split(",") if m.strip()]
    if "all" in names:  # all: Table I's seven, beside any variant named with it
        names = [*ARCHITECTURES, *(m for m in names if m != "all")]
    unknown = [m for m in names if m not in ALL_ARCHITECTURES]
    if unknown or not names:
        raise SweepError(
            f"--architecture {text!r}: unknown {', '.join(unknown) or 'none given'}; known: "
            f"{', '.join(ALL_ARCHITECTURES)} or all"
        )
    return [m for m in ALL_ARCHITECTURES if m in names]


def default_jobs(cores: int | None = None) -> int:
    """Runs at a time: the cores this process may use over :data:`CORES_PER_RUN`, at least 1."""
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, (cores or 1) // CORES_PER_RUN)


@dataclass(frozen=True)
class Job:
    """One model and seed: its run name and where its files go."""

    model: str
    seed: int
    work: Path
    out: Path

    @property
    def run(self) -> str:
        return f"{self.model}-s{self.seed}"

    @property
    def run_dir(self) -> Path:
        return self.work / self.run

    @property
    def exported(self) -> Path:
        return self.out / "runs" / self.run

    def record(self, sensors: str) -> Path:
        return self.out / "evals" / f"{self.model}__s{self.seed}__{sensors}.json"

    @property
    def refines(self) -> bool:
        return self.model == "acc-dp"

    @property
    def teaches(self) -> bool:
        return self.model == "late-acc"

    @property
    def kept_weights(self) -> Path:
        """The delivered weights kept with the exported run (see the module's text)."""
        return self.exported / POLICY_FILE

    @property
    def weights(self) -> Path:
        """The delivered weights: a refinement's final weights (its --out, as the single-seed
        reproduction delivered acc-dp); else the weights the run's evaluator scored best on its
        own starts, or the last ones where no evaluator ran."""
        if self.refines:
            return self.run_dir / "acc-dp.safetensors"
        best = self.run_dir / "checkpoints" / "best.safetensors"
        return best if best.is_file() else self.run_dir / "checkpoints" / POLICY_FILE


@dataclass(frozen=True)
class KeptPolicy:
    """A delivered policy a results folder keeps: its run, model and training seed."""

    run: str
    model: str
    seed: int
    weights: Path

    def record(self, out: Path, sensors: str, *, model: str | None = None) -> Path:
        """Where its evaluation on other starts goes: a sweep's own naming under ``out``
        (``model``: the row name, where it is not the run's model, as MODEL+RULE)."""
        return Job(model or self.model, self.seed, Path(), out).record(sensors)


def kept_policies(results: Path) -> list[KeptPolicy]:
    """Every delivered policy under a sweep's ``results`` folder (``runs/<run>/policy.safetensors``:
    every run's since 2026-12-25, the late-acc teachers' alone before), its model and seed read
    from the run's ``summary.json``:
    what ``fusion eval --weights RESULTS`` evaluates on starts the sweep never saw."""
    from fusionrl.evaluation import EvalError

    found = []
    for weights in sorted((results / "runs").glob(f"*/{POLICY_FILE}")):
        summary = weights.parent / SUMMARY_FILE
        try:
            doc = read_summary(summary)
            model, seed = str(doc["architecture"]), doc["seed"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise EvalError(f"{summary}: no readable architecture and seed ({exc})") from exc
        if not isinstance(seed, int):
            raise EvalError(f"{summary}: seed {seed!r} is not an integer")
        found.append(KeptPolicy(weights.parent.name, model, seed, weights))
    if not found:
        raise EvalError(f"{results}: no runs/*/policy.safetensors (not a sweep's results folder)")
    return found


@dataclass(frozen=True)
class SweepPlan:
    """Everything the jobs' commands depend on (``sweep.json`` records it)."""

    models: tuple[str, ...]
    seeds: tuple[int, ...]
    out: Path
    work: Path
    preset: str = "local"
    updates: int | None = None
    refine_updates: int | None = None
    refine_samples: int | None = None
    episodes: int | None = None
    configs: Path | None = None  # the starts (copied to OUT/starts.json); None: the shipped
    wall_limit_s: float = 86_400.0
    jobs: int = 1
    stop_after_s: float | None = None  # start no job after this long (a sitting's end)
    config: Path | None = None
    sets: tuple[str, ...] = ()  # --set SECTION.FIELD=VALUE, passed on to every command
    fusion: tuple[str, ...] = field(default_factory=lambda: tuple(fusion_argv()))


def plan_jobs(plan: SweepPlan) -> list[Job]:
    """The jobs in the order they start: seed by seed, Table I's order within a seed, so a
    partial sweep has every model at its first seeds; acc-dp's teacher late-acc is added where
    only acc-dp was asked for."""
    models = list(plan.models)
    if "acc-dp" in models and "late-acc" not in models:
        models.insert(models.index("acc-dp"), "late-acc")
    return [Job(m, s, plan.work, plan.out) for s in plan.seeds for m in models]


def teacher_weights(plan: SweepPlan, seed: int) -> Path:
    """The weights acc-dp of ``seed`` refines from: its late-acc's in the work folder, else the
    copy kept with the results (a later sitting on another checkout)."""
    teacher = Job("late-acc", seed, plan.work, plan.out)
    return teacher.weights if teacher.weights.is_file() else teacher.kept_weights


def planned_state(plan: SweepPlan, job: Job) -> str:
    """:func:`job_state`, except that a teacher whose weights are lost while the plan still has
    its seed's acc-dp to refine is trained again (``new``, or ``resume`` of a started run)."""
    state = job_state(job)
    if state == "done" and _teacher_lost(plan, job):
        return "resume" if (job.run_dir / "config.toml").is_file() else "new"
    return state


def _teacher_lost(plan: SweepPlan, job: Job) -> bool:
    """Whether ``job`` is a late-acc complete in the results whose weights are nowhere while
    the plan still has its seed's acc-dp to refine."""
    if not job.teaches or "acc-dp" not in plan.models:
        return False
    student = Job("acc-dp", job.seed, plan.work, plan.out)
    return job_state(student) != "done" and not teacher_weights(plan, job.seed).is_file()


def _summary(path: Path) -> dict[str, Any] | None:
    try:
        return dict(read_summary(path / SUMMARY_FILE))
    except (OSError, ValueError):
        return None


def trained(job: Job) -> bool:
    """Whether the job's run in the work folder finished and left its weights."""
    return _finished(_summary(job.run_dir), job) and job.weights.is_file()


def _finished(doc: dict[str, Any] | None, job: Job) -> bool:
    if doc is None or doc.get("ended_by") not in FINISHED:
        return False
    return not job.refines or bool(doc.get("refined_weights"))


def job_state(job: Job) -> str:
    """``done`` (exported and every record there: skipped), ``evaluate`` (the run finished:
    evaluate and export), ``resume`` (the run started and did not finish), ``new``."""
    records = all(job.record(s).is_file() for s in SENSOR_SETS)
    if records and _finished(_summary(job.exported), job):
        return "done"
    if trained(job):
        return "evaluate"
    if (job.run_dir / "config.toml").is_file():
        return "resume"
    return "new"


def _common(plan: SweepPlan, job: Job, *, resume: bool) -> list[str]:
    out = [
        "--preset",
        plan.preset,
        "--seed",
        str(job.seed),
        "--run",
        job.run,
        "--runs-dir",
        str(plan.work),
        "--wall-limit-s",
        str(plan.wall_limit_s),
    ]
    return out + _settings(plan) + (["--resume"] if resume else [])


def _settings(plan: SweepPlan) -> list[str]:
    """``--config`` and every ``--set`` of the sweep, for each command it runs."""
    out = ["--config", str(plan.config)] if plan.config is not None else []
    return out + [arg for item in plan.sets for arg in ("--set", item)]


def train_argv(plan: SweepPlan, job: Job, *, resume: bool) -> list[str]:
    """``fusion train`` (or, for acc-dp, ``fusion refine --data student`` from the same seed's
    late-acc) of ``job``."""
    if job.refines:
        teacher = teacher_weights(plan, job.seed)
        argv = [
            *plan.fusion,
            "refine",
            "--teacher",
            str(teacher),
            "--data",
            "student",
            "--out",
            str(job.weights),
            *_common(plan, job, resume=resume),
        ]
        # one budget for every model unless the refinement's is given
        refine_updates = plan.refine_updates if plan.refine_updates is not None else plan.updates
        if refine_updates is not None:
            argv += ["--updates", str(refine_updates)]
        if plan.refine_samples is not None:
            argv += ["--samples", str(plan.refine_samples)]
        return argv
    argv = [*plan.fusion, "train", "--architecture", job.model, *_common(plan, job, resume=resume)]
    return argv + (["--updates", str(plan.updates)] if plan.updates is not None else [])


def eval_argv(plan: SweepPlan, weights: str, dest: Path, *, label: str) -> list[str]:
    """``fusion eval`` of ``weights`` on every sensor set into the folder ``dest``."""
    argv = [
        *plan.fusion,
        "eval",
        "--weights",
        weights,
        "--sensors",
        "each" if weights != "random" else "all",
        "--out-dir",
        str(dest),
        "--label",
        label,
        "--skip-existing",
    ]
    if plan.episodes is not None:
        argv += ["--episodes", str(plan.episodes)]
    if plan.configs is not None or (plan.out / STARTS).is_file():
        argv += ["--starts", str(plan.out / STARTS)]
    return argv + _settings(plan)


def check_starts(plan: SweepPlan) -> None:
    """Fail (naming ``--starts``) where the starts cannot be read, or differ from the ones
    this results folder's records already ran on: every record of a sweep shares its starts."""
    from fusionrl.evaluation import EvalError, configs_digest, load_configs

    kept = plan.out / STARTS
    try:
        given = load_configs(plan.configs) if plan.configs is not None else None
        have = load_configs(kept) if kept.is_file() else None
    except (EvalError, OSError, ValueError) as exc:
        raise SweepError(f"--starts: {exc}") from exc
    if given is not None and have is not None and configs_digest(given) != configs_digest(have):
        raise SweepError(
            f"--starts {plan.configs}: differs from the starts {kept} of the "
            "records already there (one sweep, one set of starts)"
        )


# what the runs of one results folder must share: the recipe, not which of its jobs run now
RECIPE_OPTIONS: Final = {
    "preset": "--preset",
    "updates": "--updates",
    "refine_updates": "--refine-updates",
    "refine_samples": "--refine-samples",
    "episodes": "--episodes",
    "config": "--config",
    "sets": "--set",
}


def plan_doc(plan: SweepPlan) -> dict[str, Any]:
    doc = {
        k: (str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v)
        for k, v in plan.__dict__.items()
        if k != "fusion"
    }
    return {**doc, "preset_sha256": preset_digest(plan.preset)}


def preset_digest(preset: str) -> str:
    """The digest of a preset's settings (``fusionrl.core.config.presets``): the same name with
    other values (the recipe changed since a folder's runs) is another recipe."""
    from fusionrl.core.config.presets import PRESETS

    text = json.dumps(PRESETS.get(preset, {}), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def check_recipe(plan: SweepPlan) -> None:
    """Fail (naming the option) where this plan's recipe differs from the one the runs already
    in the results folder were trained with: a sweep run again on a subset of models or seeds
    is fine, a different ``--set`` or preset into the same folder would mix two recipes."""
    try:
        old = json.loads((plan.out / "sweep.json").read_text()).get("plan", {})
    except (OSError, json.JSONDecodeError, AttributeError):
        return
    new = plan_doc(plan)
    for key, option in RECIPE_OPTIONS.items():
        if key in old and old[key] != new[key]:
            raise SweepError(
                f"{option}: {new[key]!r} differs from {old[key]!r}, the recipe of the runs "
                f"already in {plan.out} (one sweep, one recipe: use another --out)"
            )
    if old.get("preset_sha256", new["preset_sha256"]) != new["preset_sha256"]:
        raise SweepError(
            f"--preset {plan.preset}: its settings changed since the runs already in {plan.out} "
            f"were trained (digest {new['preset_sha256']}, theirs {old['preset_sha256']}; "
            f"one sweep, one recipe: use another --out)"
        )
