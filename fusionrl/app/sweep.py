"""``fusion sweep``: train and evaluate a set of models x seeds, resumably, into one results folder.

Each (model, seed) is one job: ``fusion train --seed N`` (``acc-dp``: ``fusion refine --seed N``
from the delivered weights of the ``late-acc`` job of the same seed), then ``fusion eval`` on the
four sensor sets, then the run cut down to what the report reads
(``fusionrl.app.report.export_run``). The layout under ``--out``::

    runs/<model>-s<seed>/                  summary.json, config.toml, scalars.jsonl (exported);
                                           late-acc's also policy.safetensors (acc-dp's teacher)
    evals/<model>__s<seed>__<sensors>.json the evaluation records (``train_seed`` = seed)
    evals/random__all.json                 the random baseline on the same starts
    starts.json                            the starts, where --configs gave them (else the
                                           shipped ones)
    sweep.json                             the plan and each job's state, wall and CPU time

so that ``fusion report --evals OUT/evals --runs OUT/runs`` draws the page from it alone. Full run
folders (checkpoints, weights, logs) stay under ``--work``; only a teacher's delivered weights
(late-acc, which acc-dp of the same seed refines from) are kept with the results too, because the
work folder is not committed and a later sitting, on another checkout, must still refine from them.
A late-acc found complete in the results whose weights are in neither place, while acc-dp of its
seed still has to be refined, is trained again (its results replaced) rather than left unrefinable.

Resuming: a job whose exported ``summary.json`` records a finished run and whose evaluation
records all exist is skipped; a run that started and did not finish is continued with
``--resume`` (the learner from its newest checkpoint); a finished run without its records is
only evaluated and exported. A sweep stopped at any point (Ctrl-C, the end of a session) is
continued by running the same command again.

The commands run through one injectable function (``execute``), so a test swaps the real
``fusion`` processes for a fake trainer, as :class:`fusionrl.app.supervisor.RoleCommands` does.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from fusionrl.core.config.learner import ARCHITECTURES
from fusionrl.core.spec import POLICY_FILE

__all__ = [
    "CORES_PER_RUN",
    "Job",
    "SweepPlan",
    "check_recipe",
    "check_starts",
    "default_jobs",
    "job_state",
    "kept_policies",
    "parse_models",
    "parse_seeds",
    "plan_jobs",
    "run_sweep",
]

# A local run (2 actors, a learner, a replay) keeps about two cores busy: docs/experiments.md.
CORES_PER_RUN: Final = 2
SENSOR_SETS: Final = ("all", "robot+corner1", "robot+corner2", "robot")
FINISHED: Final = ("budget", "wall-limit")  # how a run that needs no more training ended
SUMMARY: Final = "summary.json"
STARTS: Final = "starts.json"  # the sweep's own starts, where the report looks for them

# argv, log file -> (exit code, CPU seconds of the process and its children)
Execute = Callable[[list[str], Path], tuple[int, float]]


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
    """Comma-separated architectures of Table I, or ``all``; in Table I's order."""
    names = list(ARCHITECTURES) if text.strip() == "all" else [
        m.strip() for m in text.split(",") if m.strip()
    ]  # fmt: skip
    unknown = [m for m in names if m not in ARCHITECTURES]
    if unknown or not names:
        raise SweepError(
            f"--models {text!r}: unknown {', '.join(unknown) or 'none given'}; known: "
            f"{', '.join(ARCHITECTURES)} or all"
        )
    return [m for m in ARCHITECTURES if m in names]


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
        """A teacher's delivered weights kept with the exported run (see the module's text)."""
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
    """Every delivered policy under a sweep's ``results`` folder (``runs/<run>/policy.safetensors``,
    today the late-acc teachers'), its model and seed read from the run's ``summary.json``:
    what ``fusion eval --weights RESULTS`` evaluates on starts the sweep never saw."""
    from fusionrl.evaluation import EvalError

    found = []
    for weights in sorted((results / "runs").glob(f"*/{POLICY_FILE}")):
        summary = weights.parent / SUMMARY
        try:
            doc = json.loads(summary.read_text())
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
    fusion: tuple[str, ...] = field(default=(sys.executable, "-m", "fusionrl"))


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
        doc = json.loads((path / SUMMARY).read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return doc if isinstance(doc, dict) else None


def _trained(job: Job) -> bool:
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
    if _trained(job):
        return "evaluate"
    if (job.run_dir / "config.toml").is_file():
        return "resume"
    return "new"


def _common(plan: SweepPlan, job: Job, *, resume: bool) -> list[str]:
    out = ["--preset", plan.preset, "--seed", str(job.seed), "--run", job.run,
           "--runs-dir", str(plan.work), "--wall-limit-s", str(plan.wall_limit_s)]  # fmt: skip
    return out + _settings(plan) + (["--resume"] if resume else [])


def _settings(plan: SweepPlan) -> list[str]:
    """``--config`` and every ``--set`` of the sweep, for each command it runs."""
    out = ["--config", str(plan.config)] if plan.config is not None else []
    return out + [arg for item in plan.sets for arg in ("--set", item)]


def train_command(plan: SweepPlan, job: Job, *, resume: bool) -> list[str]:
    """``fusion train`` (or, for acc-dp, ``fusion refine --data student`` from the same seed's
    late-acc) of ``job``."""
    if job.refines:
        teacher = teacher_weights(plan, job.seed)
        argv = [*plan.fusion, "refine", "--teacher", str(teacher), "--data", "student",
                "--out", str(job.weights), *_common(plan, job, resume=resume)]  # fmt: skip
        # one budget for every model unless the refinement's is given
        refine_updates = plan.refine_updates if plan.refine_updates is not None else plan.updates
        if refine_updates is not None:
            argv += ["--updates", str(refine_updates)]
        if plan.refine_samples is not None:
            argv += ["--samples", str(plan.refine_samples)]
        return argv
    argv = [*plan.fusion, "train", "--architecture", job.model,
            *_common(plan, job, resume=resume)]  # fmt: skip
    return argv + (["--updates", str(plan.updates)] if plan.updates is not None else [])


def eval_command(plan: SweepPlan, weights: str, dest: Path, *, label: str) -> list[str]:
    """``fusion eval`` of ``weights`` on every sensor set into the folder ``dest``."""
    argv = [*plan.fusion, "eval", "--weights", weights,
            "--sensors", "each" if weights != "random" else "all",
            "--out-dir", str(dest), "--label", label, "--skip-existing"]  # fmt: skip
    if plan.episodes is not None:
        argv += ["--episodes", str(plan.episodes)]
    if plan.configs is not None or (plan.out / STARTS).is_file():
        argv += ["--configs", str(plan.out / STARTS)]
    return argv + _settings(plan)


def check_starts(plan: SweepPlan) -> None:
    """Fail (naming ``--configs``) where the starts cannot be read, or differ from the ones
    this results folder's records already ran on: every record of a sweep shares its starts."""
    from fusionrl.evaluation import EvalError, configs_digest, load_configs

    kept = plan.out / STARTS
    try:
        given = load_configs(plan.configs) if plan.configs is not None else None
        have = load_configs(kept) if kept.is_file() else None
    except (EvalError, OSError, ValueError) as exc:
        raise SweepError(f"--configs: {exc}") from exc
    if given is not None and have is not None and configs_digest(given) != configs_digest(have):
        raise SweepError(f"--configs {plan.configs}: differs from the starts {kept} of the "
                         "records already there (one sweep, one set of starts)")  # fmt: skip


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


def _plan_doc(plan: SweepPlan) -> dict[str, Any]:
    doc = {k: (str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v)
           for k, v in plan.__dict__.items() if k != "fusion"}  # fmt: skip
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
    new = _plan_doc(plan)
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


def _keep_starts(plan: SweepPlan) -> None:
    """Copy ``--configs`` into the results folder (once), where the report finds them."""
    if plan.configs is None or (plan.out / STARTS).is_file():
        return
    (plan.out / STARTS).write_bytes(Path(plan.configs).read_bytes())


def execute_process(
    argv: list[str], log: Path, *, stop: threading.Event | None = None
) -> tuple[int, float]:
    """Run ``argv`` with its output appended to ``log``; (exit code, CPU seconds of it and
    every child it waited for). Once ``stop`` is set (the sweep got SIGINT or SIGTERM) the child
    gets SIGTERM too, whether or not the signal reached it (Ctrl-C reaches the whole process
    group, ``kill PID`` only the sweep): a training run then checkpoints and ends as
    interrupted, and the next sweep resumes it."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as f:
        f.write(f"$ {' '.join(argv)}\n")
        f.flush()
        proc = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT)
        signalled = False
        try:
            while True:
                pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
                if pid == proc.pid:
                    break
                if stop is not None and stop.is_set() and not signalled:
                    proc.send_signal(signal.SIGTERM)
                    signalled = True
                time.sleep(0.2)
        except BaseException:
            proc.terminate()
            proc.wait()
            raise
        proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, usage.ru_utime + usage.ru_stime


def _copy_records(job: Job, scratch: Path) -> None:
    """The job's records from ``fusion eval --out-dir`` into ``evals/``, each marked with the
    training seed (the report groups a model's records by it)."""
    from fusionrl.core.fileio import atomic_write_text

    for sensors in SENSOR_SETS:
        doc = json.loads((scratch / f"{job.model}__{sensors}.json").read_text())
        doc["train_seed"] = job.seed
        doc["run"] = job.run
        atomic_write_text(job.record(sensors), json.dumps(doc) + "\n", durable=False)


class _Progress:
    """The sweep's state, printed as it changes and kept in ``sweep.json``."""

    def __init__(self, plan: SweepPlan, jobs: Sequence[Job], say: Callable[[str], None]) -> None:
        self.plan, self.jobs, self._say = plan, jobs, say
        self.t0 = time.monotonic()
        self.lock = threading.Lock()
        self.path = plan.out / "sweep.json"
        doc = self._read()
        old: dict[str, dict[str, Any]] = doc.get("jobs", {})
        # the jobs of earlier runs of the sweep that this one does not plan keep their entries
        self.state: dict[str, dict[str, Any]] = {
            **old,
            **{j.run: old.get(j.run, {"model": j.model, "seed": j.seed, "state": "pending"})
               for j in jobs},
        }  # fmt: skip
        self.runs = {j.run for j in jobs}
        self.plan_doc = _plan_doc(plan)
        for key in ("models", "seeds"):  # every model and seed the folder's jobs cover
            before = doc.get("plan", {}).get(key, [])
            self.plan_doc[key] = [*before, *(v for v in self.plan_doc[key] if v not in before)]

    def _read(self) -> dict[str, Any]:
        try:
            doc = json.loads(self.path.read_text())
        except (OSError, json.JSONDecodeError):
            return {}
        if not isinstance(doc, dict) or not isinstance(doc.get("jobs", {}), dict):
            return {}
        return doc

    def say(self, message: str) -> None:
        self._say(message)

    def restart(self, job: Job) -> None:
        """A job trained again from nothing: its seconds so far move to ``replaced_*`` (what the
        sweep spent on runs it no longer has), so its own count only this run's."""
        with self.lock:
            entry = self.state[job.run]
            for k in [k for k in entry if k.endswith("_s") and not k.startswith("replaced_")]:
                entry[f"replaced_{k}"] = round(entry.get(f"replaced_{k}", 0.0) + entry.pop(k), 1)

    def update(self, job: Job, message: str | None = None, **fields: Any) -> None:
        from fusionrl.core.fileio import atomic_write_text

        with self.lock:
            entry = self.state[job.run]
            for k, v in fields.items():
                if k.endswith("_s") and isinstance(v, float):
                    v = round(entry.get(k, 0.0) + v, 1)  # summed over the sittings
                entry[k] = v
            done = sum(1 for run in self.runs if self.state[run]["state"] in ("done", "skipped"))
            doc = {"plan": self.plan_doc, "jobs": self.state}
            atomic_write_text(self.path, json.dumps(doc, indent=1, default=list) + "\n")
            if message is not None:
                elapsed = time.monotonic() - self.t0
                h, rem = divmod(int(elapsed), 3600)
                self._say(
                    f"[{done}/{len(self.jobs)} done, {h}:{rem // 60:02d}:{rem % 60:02d}] "
                    f"{job.model} seed {job.seed}: {message}"
                )


def run_job(
    plan: SweepPlan, job: Job, progress: _Progress, execute: Execute,
    stop: threading.Event | None = None,
) -> bool:  # fmt: skip
    """Train (or refine, or resume), evaluate and export one job; whether it ended done. A job
    whose process ended while ``stop`` was set (Ctrl-C, SIGTERM) is interrupted, not failed:
    the next run resumes it."""
    from fusionrl.app.report import export_run
    from fusionrl.core.fileio import atomic_write_bytes

    state = planned_state(plan, job)
    if state != "done" and job_state(job) == "done":
        progress.restart(job)
        progress.update(job, f"complete in the results but its weights are lost (neither "
                        f"{job.weights} nor {job.kept_weights}): trained again for "
                        f"acc-dp-s{job.seed}, its results replaced")  # fmt: skip
    if state == "done":
        progress.update(job, "complete in the results: skipped", state="skipped")
        return True
    log = job.run_dir.with_name(f"{job.run}.log")
    if state in ("new", "resume"):
        if job.refines and not teacher_weights(plan, job.seed).is_file():
            progress.update(job, "no late-acc of this seed to refine from", state="failed")
            return False
        argv = train_command(plan, job, resume=state == "resume")
        verb = "refining" if job.refines else "training"
        progress.update(job, f"{verb}{' (resumed)' if state == 'resume' else ''}: log {log}",
                        state="training")  # fmt: skip
        t0 = time.monotonic()
        code, cpu = execute(argv, log)
        progress.update(job, train_wall_s=time.monotonic() - t0, train_cpu_s=cpu)
        if code != 0 and stop is not None and stop.is_set():
            progress.update(job, f"{verb} interrupted: the next run resumes it",
                            state="interrupted")  # fmt: skip
            return False
        if code != 0 or not _trained(job):
            progress.update(job, f"{verb} ended with exit code {code}: see {log}", state="failed")
            return False
    progress.update(job, "evaluating on every sensor set", state="evaluating")
    scratch = job.run_dir / "evals"
    t0 = time.monotonic()
    code, cpu = execute(eval_command(plan, str(job.weights), scratch, label=job.model), log)
    progress.update(job, eval_wall_s=time.monotonic() - t0, eval_cpu_s=cpu)
    if code != 0:
        interrupted = stop is not None and stop.is_set()
        progress.update(
            job, "evaluation interrupted: the next run evaluates it" if interrupted
            else f"evaluation ended with exit code {code}: see {log}",
            state="interrupted" if interrupted else "failed",
        )  # fmt: skip
        return False
    _copy_records(job, scratch)
    export_run(job.run_dir, plan.out / "runs")
    if job.teaches:
        atomic_write_bytes(job.kept_weights, job.weights.read_bytes())
    progress.update(job, "done", state="done")
    return True


def _baseline(plan: SweepPlan, progress: _Progress, execute: Execute) -> bool:
    """The random policy on the same starts (the claim against random needs it), once."""
    dest = plan.out / "evals"
    if (dest / "random__all.json").is_file():
        return True
    code, _ = execute(eval_command(plan, "random", dest, label="random"),
                      plan.work / "random.log")  # fmt: skip
    progress.say("random baseline evaluated" if code == 0 else "random baseline failed")
    return code == 0


def run_sweep(
    plan: SweepPlan,
    *,
    execute: Execute | None = None,
    say: Callable[[str], None] = print,
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """Run every job not yet done, ``plan.jobs`` at a time (a refinement after its teacher);
    returns ``sweep.json``'s content and whether it was stopped. Jobs that fail are reported
    and left for the next run. SIGINT and SIGTERM (or ``stop``) start no new job; the running
    ones get the signal too (one process group), checkpoint and end, and are left
    interrupted for the next run to resume."""
    from fusionrl.core.lifecycle import signals_stop

    stop = stop if stop is not None else threading.Event()
    if execute is None:
        execute = functools.partial(execute_process, stop=stop)
    with signals_stop(stop):
        return _run_sweep(plan, execute, say, stop)


def _run_sweep(
    plan: SweepPlan, execute: Execute, say: Callable[[str], None], stop: threading.Event
) -> dict[str, Any]:
    jobs = plan_jobs(plan)
    for folder in (plan.out / "evals", plan.out / "runs", plan.work):
        folder.mkdir(parents=True, exist_ok=True)
    check_starts(plan)
    check_recipe(plan)
    _keep_starts(plan)
    progress = _Progress(plan, jobs, say)
    _baseline(plan, progress, execute)
    pending = list(jobs)
    finished: dict[str, bool] = {}
    lock = threading.Condition()

    t0 = time.monotonic()

    def next_job() -> Job | None:
        with lock:
            while pending:
                if stop.is_set():
                    progress.say(f"stopped: no new job; {len(pending)} left for the next run")
                    pending.clear()
                    return None
                if plan.stop_after_s is not None and time.monotonic() - t0 > plan.stop_after_s:
                    progress.say(f"{plan.stop_after_s:.0f} s passed: no new job; "
                                 f"{len(pending)} left for the next run")  # fmt: skip
                    pending.clear()
                    return None
                for job in pending:
                    teacher = f"late-acc-s{job.seed}"
                    needs = job.refines and teacher in {j.run for j in jobs}
                    if not needs or teacher in finished:
                        pending.remove(job)
                        return job
                lock.wait()  # a refinement waits for its teacher's job to end
            return None

    def worker() -> None:
        while (job := next_job()) is not None:
            ok = False
            try:
                ok = run_job(plan, job, progress, execute, stop)
            finally:
                with lock:
                    finished[job.run] = ok
                    lock.notify_all()

    threads = [threading.Thread(target=worker, daemon=True) for _ in range(max(1, plan.jobs))]
    for t in threads:
        t.start()
    for t in threads:
        while t.is_alive():
            t.join(0.5)  # the main thread stays free for the signal handler
    with progress.lock:
        return {"jobs": {j.run: progress.state[j.run] for j in jobs}, "stopped": stop.is_set()}
