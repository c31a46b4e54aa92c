"""The sweep's processes: each job's ``fusion`` commands run, ``plan.jobs`` at a time, a
refinement after its teacher, stopped cleanly by SIGINT or SIGTERM.

The commands run through one injectable function (``execute``), so a test swaps the real
``fusion`` processes for a fake trainer, as :class:`fusionrl.app.supervisor.RoleCommands` does.
"""

from __future__ import annotations

import functools
import json
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fusionrl.app.sweep.plan import (
    SENSOR_SETS,
    STARTS,
    Job,
    SweepPlan,
    check_recipe,
    check_starts,
    eval_argv,
    job_state,
    plan_jobs,
    planned_state,
    teacher_weights,
    train_argv,
    trained,
)
from fusionrl.app.sweep.progress import Progress

__all__ = ["Execute", "execute_process", "run_job", "run_sweep"]

# argv, log file -> (exit code, CPU seconds of the process and its children)
Execute = Callable[[list[str], Path], tuple[int, float]]


def _keep_starts(plan: SweepPlan) -> None:
    """Copy ``--starts`` into the results folder (once), where the report finds them."""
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


def run_job(
    plan: SweepPlan,
    job: Job,
    progress: Progress,
    execute: Execute,
    stop: threading.Event | None = None,
) -> bool:
    """Train (or refine, or resume), evaluate and export one job; whether it ended done. A job
    whose process ended while ``stop`` was set (Ctrl-C, SIGTERM) is interrupted, not failed:
    the next run resumes it."""
    from fusionrl.app.report import export_run
    from fusionrl.core.fileio import atomic_write_bytes

    state = planned_state(plan, job)
    if state != "done" and job_state(job) == "done":
        progress.restart(job)
        progress.update(
            job,
            f"complete in the results but its weights are lost (neither "
            f"{job.weights} nor {job.kept_weights}): trained again for "
            f"acc-dp-s{job.seed}, its results replaced",
        )
    if state == "done":
        progress.update(job, "complete in the results: skipped", state="skipped")
        return True
    log = job.run_dir.with_name(f"{job.run}.log")
    if state in ("new", "resume"):
        if job.refines and not teacher_weights(plan, job.seed).is_file():
            progress.update(job, "no late-acc of this seed to refine from", state="failed")
            return False
        argv = train_argv(plan, job, resume=state == "resume")
        verb = "refining" if job.refines else "training"
        progress.update(
            job, f"{verb}{' (resumed)' if state == 'resume' else ''}: log {log}", state="training"
        )
        t0 = time.monotonic()
        code, cpu = execute(argv, log)
        progress.update(job, train_wall_s=time.monotonic() - t0, train_cpu_s=cpu)
        if code != 0 and stop is not None and stop.is_set():
            progress.update(
                job, f"{verb} interrupted: the next run resumes it", state="interrupted"
            )
            return False
        if code != 0 or not trained(job):
            progress.update(job, f"{verb} ended with exit code {code}: see {log}", state="failed")
            return False
    progress.update(job, "evaluating on every sensor set", state="evaluating")
    scratch = job.run_dir / "evals"
    t0 = time.monotonic()
    code, cpu = execute(eval_argv(plan, str(job.weights), scratch, label=job.model), log)
    progress.update(job, eval_wall_s=time.monotonic() - t0, eval_cpu_s=cpu)
    if code != 0:
        interrupted = stop is not None and stop.is_set()
        progress.update(
            job,
            "evaluation interrupted: the next run evaluates it"
            if interrupted
            else f"evaluation ended with exit code {code}: see {log}",
            state="interrupted" if interrupted else "failed",
        )
        return False
    _copy_records(job, scratch)
    export_run(job.run_dir, plan.out / "runs")
    # every job's delivered weights stay with the results: a later sitting evaluates any row
    # under another rule or input from them, and acc-dp refines from late-acc's
    atomic_write_bytes(job.kept_weights, job.weights.read_bytes())
    progress.update(job, "done", state="done")
    return True


def _baseline(plan: SweepPlan, progress: Progress, execute: Execute) -> bool:
    """The random policy on the same starts (the claim against random needs it), once."""
    dest = plan.out / "evals"
    if (dest / "random__all.json").is_file():
        return True
    code, _ = execute(eval_argv(plan, "random", dest, label="random"), plan.work / "random.log")
    progress.say("random baseline evaluated" if code == 0 else "random baseline failed")
    return code == 0


def run_sweep(
    plan: SweepPlan,
    *,
    execute: Execute | None = None,
    say: Callable[[str], None] = print,
    stop: threading.Event | None = None,
    on_done: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run every job not yet done, ``plan.jobs`` at a time (a refinement after its teacher);
    returns ``sweep.json``'s content and whether it was stopped. Jobs that fail are reported
    and left for the next run. SIGINT and SIGTERM (or ``stop``) start no new job; the running
    ones get the signal too (one process group), checkpoint and end, and are left
    interrupted for the next run to resume. ``on_done(done, total)`` follows the jobs done."""
    from fusionrl.core.lifecycle import signals_stop

    stop = stop if stop is not None else threading.Event()
    if execute is None:
        execute = functools.partial(execute_process, stop=stop)
    with signals_stop(stop):
        return _run_sweep(plan, execute, say, stop, on_done)


def _run_sweep(
    plan: SweepPlan,
    execute: Execute,
    say: Callable[[str], None],
    stop: threading.Event,
    on_done: Callable[[int, int], None] | None,
) -> dict[str, Any]:
    jobs = plan_jobs(plan)
    for folder in (plan.out / "evals", plan.out / "runs", plan.work):
        folder.mkdir(parents=True, exist_ok=True)
    check_starts(plan)
    check_recipe(plan)
    _keep_starts(plan)
    progress = Progress(plan, jobs, say, on_done)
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
                    progress.say(
                        f"{plan.stop_after_s:.0f} s passed: no new job; "
                        f"{len(pending)} left for the next run"
                    )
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
