"""`fusion eval`, `fusion refine`, `fusion report`: the experiments of the paper's Sec. V.

Each command is resumable in the way a long reproduction needs: ``eval --out FILE
--skip-existing`` does nothing when FILE exists, ``refine`` resumes the learner from its
checkpoint, ``report`` is rebuilt from files at any time.
"""

from __future__ import annotations

import json
import shlex
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

from fusionrl.core.options import (
    ConfigOpt,
    ConnectOpt,
    DeviceOpt,
    JsonOpt,
    ListenOpt,
    RunOpt,
    SeedOpt,
    SetOpt,
    local_router_port,
)

EvaluateOpt = Annotated[
    bool | None,
    typer.Option(
        "--eval/--no-eval",
        help="When the run ends, evaluate its policy greedily on the 100 shipped starts beside "
        "the references (standing still, random actions, the scripted controller) into "
        "summary.json.",
    ),
]

__all__ = ["register"]

SensorsOpt = Annotated[
    str,
    typer.Option(
        "--sensors",
        help="Sensors present: all, robot, robot+corner1 or robot+corner2 (Fig. 5); several "
        "comma-separated, or 'each' for all four (with --out-dir).",
    ),
]


class ActionRule(StrEnum):
    """How a network's Q-values become an action (``fusion eval --rule``;
    fusionrl.models.policy)."""

    greedy = "greedy"
    no_undo = "no-undo"


def eval_command(
    policy: Annotated[
        str,
        typer.Option(
            "--weights",
            help="The policy: a weights file (safetensors), 'random' or 'scripted' (the "
            "controller that knows the true poses), or a fusion sweep results folder: every "
            "policy it keeps, each record marked with its training seed, into --out-dir "
            "(evals/ and starts.json, for fusion compare and fusion report).",
        ),
    ],
    sensors: SensorsOpt = "all",
    episodes: Annotated[
        int | None, typer.Option("--episodes", min=1, help="The first N configurations (all).")
    ] = None,
    configs: Annotated[
        Path | None,
        typer.Option("--configs", help="Start configurations (default: the shipped 100)."),
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the random policy.")] = 0,
    label: Annotated[
        str | None, typer.Option("--label", help="Model name in the report (file stem).")
    ] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Write the full record here.")] = None,
    out_dir: Annotated[
        Path | None,
        typer.Option("--out-dir", help="Write each record to DIR/<model>__<sensors>.json."),
    ] = None,
    skip_existing: Annotated[
        bool, typer.Option("--skip-existing", help="Skip a sensor set whose record exists.")
    ] = False,
    device: Annotated[
        str,
        typer.Option(
            "--device", help="Where the network runs: auto (CUDA when present), cpu, cuda."
        ),
    ] = "auto",
    no_references: Annotated[
        bool,
        typer.Option(
            "--no-references", help="Skip the random, scripted and stand-still references."
        ),
    ] = False,
    rule: Annotated[
        ActionRule,
        typer.Option(
            "--rule",
            help="How a network's Q-values become an action: greedy (the paper's argmax) or "
            "no-undo (the argmax among the moves that do not undo the last one); a rule other "
            "than greedy names the rows MODEL+RULE.",
        ),
    ] = ActionRule.greedy,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Run a policy greedily from the fixed start configurations (Sec. V-B), beside the
    references on the same starts: random actions, the scripted controller and standing still,
    with the normalised score (0: random, 1: scripted).

    The arena's rules come from the settings ([arena] of --config, FUSION_ARENA__*); its
    fault model is off, so only --sensors decides which sensors are missing.
    """
    from fusionrl.core.options import settings_or_exit
    from fusionrl.evaluation import SENSOR_SETS, EvalError, load_configs
    from fusionrl.evaluation import references as reference_runs

    arena = settings_or_exit(config, sets=set_).arena
    device = _torch_device(device)

    sets = list(SENSOR_SETS) if sensors == "each" else [x.strip() for x in sensors.split(",")]
    model = label or (policy if policy in ("random", "scripted") else Path(policy).stem)
    if rule is not ActionRule.greedy and policy in ("random", "scripted"):
        typer.echo(f"error: --rule {rule.value} applies to a network, not to {policy}", err=True)
        raise typer.Exit(2)
    if rule is not ActionRule.greedy and label is None:
        model = f"{model}+{rule.value}"
    if out is not None and (out_dir is not None or len(sets) > 1):
        typer.echo("error: --out takes one sensor set; use --out-dir for several", err=True)
        raise typer.Exit(2)
    results = Path(policy) if Path(policy).is_dir() else None
    if results is not None and (out_dir is None or label is not None or out is not None):
        typer.echo(f"error: --weights {policy} is a results folder: give --out-dir (a results "
                   "folder of its own) and neither --out nor --label", err=True)  # fmt: skip
        raise typer.Exit(2)
    records = []
    try:
        cfgs = load_configs(configs)
        if episodes is not None:
            if episodes > len(cfgs):
                raise EvalError(
                    f"--episodes {episodes} exceeds the {len(cfgs)} configurations of "
                    f"{configs or 'the shipped file'}"
                )
            cfgs = cfgs[:episodes]
        refs = None if no_references else reference_runs(cfgs, seed=seed, arena=arena)
        if results is not None:
            assert out_dir is not None
            records = _eval_kept(
                results, out_dir, cfgs, sets, refs, configs=configs, seed=seed, arena=arena,
                device=device, skip_existing=skip_existing, rule=rule.value,
            )  # fmt: skip
            sets = []
        for sensor_set in sets:
            records.append(_one_record(
                policy, sensor_set, cfgs, refs,
                dest=out if out_dir is None else out_dir / f"{model}__{sensor_set}.json",
                meta={"model": model}, skip_existing=skip_existing, seed=seed, arena=arena,
                device=device, rule=rule.value,
                command=_eval_line(policy, sensor_set, episodes, configs, seed, label, rule.value),
            ))  # fmt: skip
    except EvalError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    if json_out:
        typer.echo(json.dumps(records[0] if len(records) == 1 else {"evaluations": records}))
    else:
        for record in records:
            _print_summary(record)


def _eval_kept(
    results: Path,
    out: Path,
    cfgs: Any,
    sets: list[str],
    refs: dict[str, Any] | None,
    *,
    configs: Path | None,
    seed: int,
    arena: Any,
    device: str,
    skip_existing: bool,
    rule: str,
) -> list[dict[str, Any]]:
    """``--weights RESULTS``: each policy a sweep's results folder keeps, on these starts, into
    ``out/evals/<model>__s<seed>__<sensors>.json`` marked with its training seed, the starts into
    ``out/starts.json``: a results folder that fusion compare and fusion report read as a
    sweep's, for the check on starts that nothing was tuned on."""
    from fusionrl.app.sweep import STARTS, kept_policies
    from fusionrl.evaluation import (
        EvalError,
        configs_digest,
        load_configs,
        save_configs,
    )

    kept = kept_policies(results)
    starts = out / STARTS
    if starts.is_file() and configs_digest(load_configs(starts)) != configs_digest(cfgs):
        raise EvalError(f"--out-dir {out}: its {STARTS} holds other starts than these")
    out.mkdir(parents=True, exist_ok=True)
    if not starts.is_file():  # the file as given (its seed and generator) unless cut down
        whole = configs is not None and len(load_configs(configs)) == len(cfgs)
        if whole:
            assert configs is not None
            starts.write_bytes(configs.read_bytes())
        else:
            save_configs(starts, cfgs)
    records = []
    for i, policy in enumerate(kept, 1):
        for sensor_set in sets:
            model = policy.model if rule == "greedy" else f"{policy.model}+{rule}"
            weights = str(policy.weights)
            records.append(_one_record(
                weights, sensor_set, cfgs, refs, dest=policy.record(out, sensor_set, model=model),
                meta={"model": model, "train_seed": policy.seed, "run": policy.run},
                skip_existing=skip_existing, seed=seed, arena=arena, device=device, rule=rule,
                command=_eval_line(weights, sensor_set, None, configs, seed, model, rule),
                progress=f"[{i}/{len(kept)}] {policy.run} {sensor_set}: ",
            ))  # fmt: skip
    return records


def _one_record(
    policy: str,
    sensors: str,
    cfgs: Any,
    refs: dict[str, Any] | None,
    *,
    dest: Path | None,
    meta: dict[str, Any],
    command: str,
    skip_existing: bool,
    seed: int,
    arena: Any,
    device: str,
    rule: str,
    progress: str = "",
) -> dict[str, Any]:
    """One evaluation record of ``fusion eval``: read back where ``skip_existing`` finds it,
    else evaluated, marked with ``meta`` and its command, scored against the references (they
    always run with every sensor: they see all) and written atomically to ``dest`` (a stopped
    reproduction never leaves half a record)."""
    from fusionrl.core.fileio import atomic_write_text
    from fusionrl.evaluation import evaluate, quality

    if dest is not None and skip_existing and dest.exists():
        typer.echo(f"{dest} exists: skipped", err=True)
        doc: dict[str, Any] = json.loads(dest.read_text())
        return doc
    result = evaluate(policy, configs=cfgs, sensors=sensors, seed=seed, arena=arena,
                      device=device, rule=rule)  # fmt: skip
    result.meta.update(meta, command=command)
    record = result.to_dict()
    if refs is not None:
        record["quality"] = quality(result, refs)
    if dest is not None:
        dest.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(dest, json.dumps(record) + "\n", durable=False)
        typer.echo(f"{progress}wrote {dest}", err=True)
    return record


def _eval_line(
    policy: str,
    sensors: str,
    episodes: int | None,
    configs: Path | None,
    seed: int,
    label: str | None,
    rule: str = "greedy",
) -> str:
    """The command that reproduces one record (the report lists it beside the table)."""
    parts = ["fusion", "eval", "--weights", policy, "--sensors", sensors]
    if rule != "greedy":
        parts += ["--rule", rule]
    if episodes is not None:
        parts += ["--episodes", str(episodes)]
    if configs is not None:
        parts += ["--configs", str(configs)]
    if policy == "random" and seed != 0:
        parts += ["--seed", str(seed)]
    if label is not None:
        parts += ["--label", label]
    return " ".join(shlex.quote(p) for p in parts)


def _torch_device(name: str) -> str:
    """``auto``: CUDA when present, else CPU (as the learner's ``learner.device``); a device
    that is not there ends the command with exit code 2."""
    from fusionrl.learner.learner import pick_device

    try:
        return str(pick_device(name))
    except (ValueError, RuntimeError) as exc:
        typer.echo(f"error: --device: {exc}", err=True)
        raise typer.Exit(2) from exc


def _print_summary(record: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    s = record["summary"]
    q = record.get("quality")
    title = f"{record['model']} · sensors {record['sensors']} · {int(s['episodes'])} starts"
    if q is not None:
        title += f" · normalised score {q['normalised_score']:.2f} (0 random, 1 scripted)"
    table = Table(title=title)
    for col in ("policy", "median return", "IQR", "mean return", "grips", "within 10 cm"):
        table.add_column(col, justify="right")
    table.add_row(
        str(record["model"]),
        f"{s['median_return']:.2f}",
        f"{s['iqr_return']:.2f}",
        f"{s['mean_return']:.2f}",
        f"{100 * s['success_rate']:.0f}%",
        f"{100 * s['within_10cm']:.0f}%",
    )
    if q is not None:
        for name in ("stand_still", "random", "scripted"):
            grips = q.get(f"{name}_success_rate")
            near = q.get(f"{name}_within_10cm")
            table.add_row(
                name.replace("_", "-"),
                f"{q[f'{name}_median_return']:.2f}",
                "",
                "",
                "" if grips is None else f"{100 * grips:.0f}%",
                "" if near is None else f"{100 * near:.0f}%",
            )
    Console().print(table)


def report_command(
    evals: Annotated[Path, typer.Option("--evals", help="Folder of `fusion eval --out` records.")],
    runs: Annotated[
        Path | None, typer.Option("--runs", help="Folder of training runs (Fig. 3).")
    ] = None,
    out: Annotated[Path, typer.Option("--out", help="Where the page and figures go.")] = Path(
        "docs"
    ),
    name: Annotated[str, typer.Option("--name", help="File name of the page.")] = "results.md",
    configs: Annotated[
        Path | None,
        typer.Option(
            "--configs",
            help="The starts the records ran on, for the references and strata (default: a "
            "starts.json beside --evals, else the shipped 100; the records' digest decides).",
        ),
    ] = None,
    export_from: Annotated[
        Path | None,
        typer.Option(
            "--export-from",
            help="First copy every finished run under this folder (full run folders) into "
            "--runs, keeping only its summary, config and scalars (small, to commit).",
        ),
    ] = None,
    json_out: JsonOpt = False,
) -> None:
    """Draw Figures 3-6 and write the results table and the claims check as markdown."""
    from fusionrl.app.report import export_run, write_report
    from fusionrl.evaluation import EvalError

    if not evals.is_dir():
        typer.echo(f"error: --evals {evals} is not a folder", err=True)
        raise typer.Exit(2)
    if export_from is not None:
        if runs is None or not export_from.is_dir():
            typer.echo("error: --export-from needs a folder of runs and --runs", err=True)
            raise typer.Exit(2)
        for run in sorted(p for p in export_from.iterdir() if (p / "summary.json").is_file()):
            typer.echo(f"exported {export_run(run, runs)}", err=True)
    try:
        written = write_report(evals, runs, out, name=name, configs=configs)
    except EvalError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    if json_out:
        typer.echo(json.dumps(written))
    else:
        typer.echo(f"wrote {written['markdown']} and {len(written['figures'])} figures")


def _evals_folder(path: Path, option: str) -> Path:
    """A sweep's results folder (its ``evals/``) or a folder of records itself."""
    folder = path / "evals" if (path / "evals").is_dir() else path
    if not folder.is_dir():
        typer.echo(f"error: {option} {path}: not a folder of evaluation records", err=True)
        raise typer.Exit(2)
    return folder


def compare_command(
    base: Annotated[
        Path,
        typer.Option(
            "--base", help="Results folder of the recipe compared against (or its evals/)."
        ),
    ],
    against: Annotated[
        Path,
        typer.Option(
            "--against", help="Results folder of the recipe with the lever (or its evals/)."
        ),
    ],
    model: Annotated[
        str, typer.Option("--architecture", help="The Table I model both folders trained.")
    ] = "late-acc",
    sensors: Annotated[
        str, typer.Option("--sensors", help="Sensor set of the records (all, robot, ...).")
    ] = "all",
    against_model: Annotated[
        str | None,
        typer.Option(
            "--against-model",
            help="The row name in --against where it is not --architecture's: MODEL+RULE, the "
            "same model acting under another action rule (fusion eval --rule).",
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Also write the table to this markdown file.")
    ] = None,
    json_out: JsonOpt = False,
) -> None:
    """Two recipes of one model on the same starts: grips, within 10 cm, median and IQM return,
    loops and collisions of each, and the paired difference with a 95% interval (a bootstrap
    over each recipe's seeds and the shared starts, stratified as the report's), with a verdict
    (better, worse, undecided) that only an interval clear of zero decides."""
    from fusionrl.app.report.compare import compare, comparison_table
    from fusionrl.app.report.load import load_eval_seeds
    from fusionrl.app.report.page import find_starts
    from fusionrl.app.report.strata import start_strata
    from fusionrl.evaluation import EvalError

    folders = {
        "--base": _evals_folder(base, "--base"),
        "--against": _evals_folder(against, "--against"),
    }
    try:
        loaded = {opt: load_eval_seeds(folder) for opt, folder in folders.items()}
        rows = {"--base": model, "--against": against_model or model}
        for opt, seeds in loaded.items():
            if (rows[opt], sensors) not in seeds:
                have = sorted({f"{m} ({s})" for m, s in seeds})
                typer.echo(f"error: {opt} {folders[opt]}: no records of {rows[opt]} ({sensors}); "
                           f"it has {', '.join(have) or 'none'}", err=True)  # fmt: skip
                raise typer.Exit(2)
        pair = {opt: seeds[(rows[opt], sensors)] for opt, seeds in loaded.items()}
        found = find_starts({(model, sensors): pair["--base"]}, None, folders["--base"])
        strata = start_strata(found[0]) if found is not None else None
        result = compare(pair["--base"], pair["--against"], model=model, sensors=sensors,
                         strata=strata)  # fmt: skip
    except EvalError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    names = (str(base), str(against))
    table = comparison_table(result, *names)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(table)
    if json_out:
        typer.echo(json.dumps({**result.to_dict(), "base": names[0], "against": names[1],
                               "stratified": strata is not None}))  # fmt: skip
    else:
        typer.echo(table, nl=False)
        if strata is None:
            typer.echo("(starts not found beside the records: the bootstrap is not stratified)")


class RefineData(StrEnum):
    """Who fills the refinement pool (``fusion refine --data``)."""

    teacher = "teacher"
    student = "student"


def refine_command(
    teacher: Annotated[Path, typer.Option("--teacher", help="Trained late-acc weights file.")],
    out: Annotated[
        Path, typer.Option("--out", help="Where the refined acc-dp weights are copied.")
    ] = Path("results/acc-dp.safetensors"),
    updates: Annotated[
        int | None, typer.Option("--updates", min=1, help="Minibatches (paper: 1M).")
    ] = None,
    samples: Annotated[
        int | None,
        typer.Option("--samples", min=1, help="Experience pool of teacher samples (paper: 5M)."),
    ] = None,
    epsilon: Annotated[
        float,
        typer.Option(
            "--epsilon", min=0.0, max=1.0, help="The acting policy's epsilon (0: greedy)."
        ),
    ] = 0.0,
    data: Annotated[
        RefineData,
        typer.Option(
            "--data",
            help="Who acts to fill the pool: teacher (the paper: the teacher's weights file, all "
            "sensors) or student (the refined weights as they learn, with corner sensors hidden "
            "per episode; the teacher still labels every state with all sensors).",
        ),
    ] = RefineData.teacher,
    hide_p: Annotated[
        float,
        typer.Option(
            "--hide-p",
            min=0.0,
            max=1.0,
            help="With --data student: the chance per episode that each corner sensor is hidden "
            "from the student (0.5, as DropPath's rate).",
        ),
    ] = 0.5,
    actors: Annotated[int | None, typer.Option("--actors", min=0, help="Actor processes.")] = None,
    envs: Annotated[int | None, typer.Option("--envs", min=1, help="Arenas per actor (K).")] = None,
    min_size: Annotated[
        int | None, typer.Option("--min-size", help="Replay size before sampling starts.")
    ] = None,
    wall_limit_s: Annotated[
        float | None,
        typer.Option("--wall-limit-s", help="Stop after this many seconds (wall clock)."),
    ] = None,
    preset: Annotated[
        str | None,
        typer.Option(
            "--preset",
            help="Base settings under the refinement recipe: local (default), quality or paper.",
        ),
    ] = None,
    device: DeviceOpt = None,
    runs_dir: Annotated[str | None, typer.Option("--runs-dir", help="Folder of runs.")] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue runs/<run>/ instead of archiving it.")
    ] = False,
    evaluate: EvaluateOpt = True,
    seed: SeedOpt = None,
    run: RunOpt = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Eq. 3: refine acc-dp from a late-acc teacher (Sec. V-C).

    The same distributed run as `fusion train` (router, replay, learner, actors under the local
    supervisor), with the learner in mode refine (student acc-dp initialised from the teacher,
    DropPath 0.5 on each remote sensor, ray dropout 0.025). With --data teacher (the paper) the
    actors act with the teacher's weights file greedily; with --data student they act with the
    student's newest weights, each corner sensor hidden from it per episode with --hide-p, so
    the pool holds the states the student reaches when sensors are missing (DAgger, Ross et al.
    2011). The refined weights are copied to --out when the run ends by its budget or wall
    limit; a stopped run is continued with --resume.
    """
    from fusionrl.core.config.presets import merge_sections, refine_recipe
    from fusionrl.core.config.seeds import seed_overrides
    from fusionrl.core.options import settings_or_exit

    if connect:
        typer.echo("error: --connect: refine starts its own local router (use --listen)", err=True)
        raise typer.Exit(2)
    teacher_path = _check_teacher(teacher)
    recipe = refine_recipe(str(teacher_path), data=data.value, hide_p=hide_p, epsilon=epsilon)
    overrides = merge_sections(recipe, {
        "zenoh": {"run": run or "refine-acc-dp"},
        "learner": {"total_updates": updates, "device": device},
        "actor": {"num_envs": envs},
        "replay": {"capacity": samples, "min_size_to_sample": min_size},
        "cluster": {
            "actors": actors,
            "wall_limit_s": wall_limit_s,
            "runs_dir": runs_dir,
            "evaluate": evaluate,
        },
    }, seed_overrides(seed))  # fmt: skip
    port = local_router_port(listen)
    if port is not None:
        overrides["cluster"]["router_port"] = port
    settings = settings_or_exit(config, overrides, preset=preset or "local", sets=set_)
    code = _run_refine(settings, out=out, resume=resume, json_out=json_out, seed=seed)
    raise typer.Exit(code)


def _check_teacher(teacher: Path) -> Path:
    """The teacher must be a late-acc weights file (the paper refines Late (acc), Sec. V-C)."""
    from fusionrl.models import weights

    try:
        weights.load(teacher, expect_architecture="late-acc")
    except FileNotFoundError as exc:
        typer.echo(f"error: --teacher {teacher} does not exist", err=True)
        raise typer.Exit(2) from exc
    except ValueError as exc:  # fusionrl.models.weights.WeightsError
        typer.echo(f"error: --teacher {teacher}: {exc}", err=True)
        raise typer.Exit(2) from exc
    return teacher.resolve()


def _run_refine(
    settings: Any, *, out: Path, resume: bool, json_out: bool, seed: int | None = None
) -> int:
    """The refinement run under the local supervisor; returns the exit code."""
    import time

    from rich.console import Console

    from fusionrl.app.children import ClusterError
    from fusionrl.app.summary import finish_run
    from fusionrl.app.supervisor import ClusterStatus, run_local
    from fusionrl.core.fileio import atomic_write_text

    console = Console(stderr=True)
    run_dir = Path(settings.cluster.runs_dir) / settings.zenoh.run
    if not resume and (run_dir / "config.toml").exists():
        moved = run_dir.with_name(f"{run_dir.name}.{time.strftime('%Y%m%dT%H%M%S')}")
        run_dir.rename(moved)  # nothing is deleted (as `fusion train` does)
        console.print(f"{run_dir} held an earlier run: moved it to {moved}")
    lc = settings.learner
    console.print(
        f"refine [bold]{lc.architecture}[/] from {lc.teacher} in {run_dir}: {lc.total_updates:,} "
        f"updates, DropPath p={lc.droppath_p}, ray dropout {lc.ray_dropout_p}, pool "
        f"{settings.replay.capacity:,} samples from {settings.cluster.actors} "
        f"{'teacher' if settings.actor.weights_path else 'student'} actors"
    )
    last = [0.0]

    def on_status(s: ClusterStatus) -> None:
        if time.monotonic() - last[0] >= 10.0:
            last[0] = time.monotonic()
            loss = "-" if s.loss is None else f"{s.loss:.4f}"
            console.print(
                f"  {s.learner_steps:,}/{s.total_updates:,} updates  loss {loss}  "
                f"replay {s.replay_size or 0:,}  {s.elapsed_s:.0f} s"
            )

    try:
        result = run_local(settings, run_dir=run_dir, on_status=on_status, log=console.log)
    except ClusterError as exc:
        console.print(f"[red]error:[/] {exc}")
        return 1
    console.print(f"refinement ended ({result.reason}) after {result.wall_s:.0f} s")
    if result.reason == "interrupted":
        return 130
    summary = finish_run(settings, result, run_dir=run_dir, console=console, seed=seed)
    summary["mode"] = "refine"
    summary["teacher"] = lc.teacher
    copied = None
    if result.policy_path is not None and result.reason in ("budget", "wall-limit"):
        from fusionrl.core.fileio import atomic_write_bytes

        atomic_write_bytes(out, result.policy_path.read_bytes())
        copied = str(out)
        console.print(f"refined weights: {out}")
    summary["refined_weights"] = copied
    atomic_write_text(run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    if json_out:
        typer.echo(json.dumps(summary))
    return 0 if copied else 1


def probe_command(
    preset: Annotated[
        str | None, typer.Option("--preset", help="Settings preset (default: local).")
    ] = None,
    updates: Annotated[
        int | None, typer.Option("--updates", min=1, help="Learner updates (learner budget).")
    ] = None,
    period_updates: Annotated[
        int, typer.Option("--period-updates", min=1, help="Evaluate every N updates.")
    ] = 5_000,
    episodes: Annotated[
        int, typer.Option("--episodes", min=1, help="Starts of each evaluation.")
    ] = 100,
    eval_seed: Annotated[
        int, typer.Option("--eval-seed", help="Seed the evaluation starts are drawn with.")
    ] = 101,
    seed: Annotated[int, typer.Option("--seed", help="Seed of networks, arenas, sampling.")] = 0,
    out: Annotated[
        Path | None, typer.Option("--out", help="Append each record to this JSON-lines file.")
    ] = None,
    save: Annotated[
        Path | None, typer.Option("--save", help="Write the trained weights here.")
    ] = None,
    device: DeviceOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """A learning probe: train in one process (no zenoh) with an exact ratio of acting to
    learning, and print a learning-curve record every --period-updates updates."""
    from fusionrl.app.probe import ProbeResult, probe
    from fusionrl.core.options import settings_or_exit

    settings = settings_or_exit(
        config, {"learner": {"device": device}}, preset=preset or "local", sets=set_
    )
    done: list[ProbeResult] = []
    for record in probe(
        settings, updates=updates, eval_every=period_updates, eval_episodes=episodes,
        eval_seed=eval_seed, seed=seed, result=done,
    ):  # fmt: skip
        line = json.dumps(record)
        typer.echo(line)
        if out is not None:
            out.parent.mkdir(parents=True, exist_ok=True)
            with open(out, "a") as f:
                f.write(line + "\n")
    if save is not None and done:
        from fusionrl.models import weights

        weights.save(save, done[0].net, architecture=settings.learner.architecture,
                     version=1, learner_step=int(done[0].record.get("update", 0)))  # fmt: skip
        typer.echo(f"wrote {save}", err=True)


def curves_command(
    files: Annotated[list[Path], typer.Argument(help="Probe record files (JSON lines).")],
    out: Annotated[Path, typer.Option("--out", help="The PNG to write.")] = Path("curves.png"),
    json_out: JsonOpt = False,
) -> None:
    """Plot probe learning curves (seeds of one recipe: RECIPE__seedN.jsonl) and print each
    recipe's final figures and its updates / seconds to 25% and 50% within 10 cm and grips."""
    from fusionrl.app.curves import load_curves, plot_curves, summarise

    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        typer.echo(f"error: no such file: {', '.join(missing)}", err=True)
        raise typer.Exit(2)
    curves = load_curves(files)
    table = summarise(curves)
    plot_curves(curves, out)
    if json_out:
        typer.echo(json.dumps({"plot": str(out), "recipes": table}))
        return
    for row in table:
        typer.echo(
            f"{row['recipe']:<28} seeds {row['seeds']} updates {row['updates']:>7,}  within "
            f"{100 * row['within_10cm']:5.1f}%  grips {100 * row['success_rate']:5.1f}%  "
            f"median {row['median_return']:7.2f}  updates to 50% within "
            f"{row['update_to_50pct_within_10cm']}  to 50% grips "
            f"{row['update_to_50pct_success_rate']}"
        )
    typer.echo(f"wrote {out}", err=True)


def starts_command(
    out: Annotated[Path, typer.Option("--out", help="JSON file of the starts (overwritten).")],
    seed: Annotated[int, typer.Option("--seed", help="Seed of the draw.")],
    episodes: Annotated[
        int, typer.Option("--episodes", min=1, help="How many starts (one per episode).")
    ] = 100,
) -> None:
    """Draw fresh start configurations with the arena's own sampler (as an episode's reset
    draws them) into a file for fusion eval --configs and fusion sweep --configs: starts that
    nothing was tuned on. The draw depends on (--episodes, --seed) only;
    the first k of a longer draw equal a draw of k."""
    from fusionrl.evaluation import configs_digest, draw_configs, save_configs

    configs = draw_configs(episodes, seed=seed)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_configs(out, configs, seed=seed)
    typer.echo(f"wrote {episodes} starts (seed {seed}, digest {configs_digest(configs)}) to {out}")


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    app.command("probe")(probe_command)
    app.command("curves")(curves_command)
    app.command("eval")(eval_command)
    app.command("starts")(starts_command)
    app.command("report")(report_command)
    app.command("compare")(compare_command)
    app.command("refine")(refine_command)
