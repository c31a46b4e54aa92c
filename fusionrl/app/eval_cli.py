"""`fusion eval` and `fusion starts`: a policy run from fixed start configurations beside the
references (Sec. V-B), and fresh starts drawn for it.

``eval --out FILE --skip-existing`` does nothing when FILE exists, so a long reproduction
resumes where it stopped.

A network acts under ``--rule`` when it is given, else under the rule its weights file records
(``action_rule`` in the metadata, ``fusionrl.models.weights``), else greedy
(``fusionrl.core.action_rule.resolve_rule``); each record says which (``action_rule``) and where it
came from (``action_rule_source``: command line, weights or default), and a rule other than greedy
names its rows MODEL+RULE whatever its source.

``--corners swapped`` feeds every episode, in place of its own corner scans, those another
episode of the batch observes at the same step (one fixed pairing, a derangement drawn from
``--seed``; ``fusionrl.evaluation.CornerSwap``): what the corner lidars are worth to a policy. Its
rows are named MODEL[+RULE]+swapped-corners and its records say ``corners``, ``corner_pairing``
and ``corner_partners``.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, TypeAlias

import typer

from fusionrl.core.options import (
    Architecture,
    ConfigOpt,
    DeviceOpt,
    JsonOpt,
    Rule,
    RuleOpt,
    SetOpt,
    StartsOpt,
    choices,
    value,
)
from fusionrl.core.spec import SENSOR_SETS

__all__ = ["register"]

RuleChoice = Rule  # --rule: auto or one of fusionrl.core.action_rule.ACTION_RULES
AUTO: Literal["auto"] = "auto"  # --rule: the weights' own rule, else greedy
REFERENCES = ("random", "scripted")  # policies that are no network: no rule applies
# --corners: fusionrl.evaluation.CORNERS (whose corner scans each episode's policy sees)
CornersChoice = Literal["own", "swapped"]
SWAPPED_SUFFIX = "+swapped-corners"  # the rows of --corners swapped, after any +RULE

# --sensors of fusion eval: a sensor set of Fig. 5, or each of them
if TYPE_CHECKING:
    EvalSensors: TypeAlias = str
else:
    EvalSensors = choices("EvalSensors", (*SENSOR_SETS, "each"))
SensorsOpt = Annotated[
    list[EvalSensors] | None,
    typer.Option(
        "--sensors",
        help="Sensors present (Fig. 5; default all); repeat it for several sets, or give each "
        "for all four (with --out-dir).",
    ),
]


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
    architecture: Annotated[
        Architecture | None,
        typer.Option(
            "--architecture",
            help="The Table I network the weights must be (another is refused); of a results "
            "folder, only the policies of this network.",
        ),
    ] = None,
    sensors: SensorsOpt = None,
    episodes: Annotated[
        int | None, typer.Option("--episodes", min=1, help="The first N configurations (all).")
    ] = None,
    configs: StartsOpt = None,
    seed: Annotated[
        int,
        typer.Option(
            "--seed", help="Seed of the random policy and of the pairing of --corners swapped."
        ),
    ] = 0,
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
    device: DeviceOpt = "auto",
    no_references: Annotated[
        bool,
        typer.Option(
            "--no-references", help="Skip the random, scripted and stand-still references."
        ),
    ] = False,
    rule: RuleOpt = AUTO,
    corners: Annotated[
        CornersChoice,
        typer.Option(
            "--corners",
            help="Whose corner scans a network sees: own, or swapped: each episode sees, in "
            "place of its own two corner scans, those another episode observes at the same "
            "step (one fixed pairing, a derangement drawn from --seed; held once that episode "
            "has ended; presence kept), its own robot scan and arena otherwise. Rows are named "
            "MODEL+swapped-corners.",
        ),
    ] = "own",
    config: ConfigOpt = None,
    set_: SetOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Run a policy from the fixed start configurations (Sec. V-B), beside the references on
    the same starts: random actions, the scripted controller and standing still, with the
    normalised score (0: random, 1: scripted). A network acts under --rule, by default the
    rule its weights record (greedy where they record none).

    The arena's rules come from the settings (the arena section of --config,
    FUSION_ARENA__*); its fault model is off, so only --sensors decides which sensors are
    missing.
    """
    from fusionrl.core.options import settings_or_exit
    from fusionrl.evaluation import EvalError, load_configs
    from fusionrl.evaluation import references as reference_runs

    arena = settings_or_exit(config, sets=set_).arena
    torch_device = _torch_device(value(device) or "auto")
    rule, architecture = value(rule), value(architecture)
    chosen = [value(x) for x in sensors or ["all"]]
    if "each" in chosen and len(chosen) > 1:
        typer.echo("error: --sensors each is all four sets: give it alone", err=True)
        raise typer.Exit(2)
    sets = list(SENSOR_SETS) if chosen == ["each"] else list(dict.fromkeys(chosen))
    given = None if rule == AUTO else rule
    if given not in (None, "greedy") and policy in REFERENCES:
        typer.echo(f"error: --rule {rule} applies to a network, not to {policy}", err=True)
        raise typer.Exit(2)
    if architecture is not None and policy in REFERENCES:
        typer.echo(f"error: --architecture applies to a network, not to {policy}", err=True)
        raise typer.Exit(2)
    if corners != "own" and policy in REFERENCES:
        typer.echo(f"error: --corners {corners} applies to a network, not to {policy}", err=True)
        raise typer.Exit(2)
    if out is not None and (out_dir is not None or len(sets) > 1):
        typer.echo(
            "error: --out (a file) takes one sensor set; use --out-dir for several", err=True
        )
        raise typer.Exit(2)
    results = Path(policy) if Path(policy).is_dir() else None
    if results is not None and (out_dir is None or label is not None or out is not None):
        typer.echo(
            f"error: --weights {policy} is a results folder: give --out-dir (a results "
            "folder of its own) and neither --out nor --label",
            err=True,
        )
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
        if corners == "swapped" and len(cfgs) < 2:
            raise EvalError(
                f"--corners swapped needs at least 2 starts (each episode sees another's "
                f"corner scans); got {len(cfgs)}"
            )
        if architecture is not None and results is None:
            _check_architecture(Path(policy), architecture)
        refs = None if no_references else reference_runs(cfgs, seed=seed, arena=arena)
        network = policy not in REFERENCES and results is None  # a folder: each file's own
        used, source = rule_of(given, policy) if network else ("greedy", "")
        model = label or (policy if policy in REFERENCES else Path(policy).stem)
        if used != "greedy" and label is None:
            model = f"{model}+{used}"
        if corners == "swapped" and label is None:
            model = f"{model}{SWAPPED_SUFFIX}"
        if results is not None:
            assert out_dir is not None
            records = _eval_kept(
                results,
                out_dir,
                cfgs,
                sets,
                refs,
                configs=configs,
                seed=seed,
                arena=arena,
                device=torch_device,
                skip_existing=skip_existing,
                given=given,
                corners=corners,
                architecture=architecture,
            )
            sets = []
        for sensor_set in sets:
            records.append(
                _one_record(
                    policy,
                    sensor_set,
                    cfgs,
                    refs,
                    dest=out if out_dir is None else out_dir / f"{model}__{sensor_set}.json",
                    meta={"model": model, **_rule_meta(source)},
                    skip_existing=skip_existing,
                    seed=seed,
                    arena=arena,
                    device=torch_device,
                    rule=used,
                    corners=corners,
                    command=_eval_line(
                        policy,
                        sensor_set,
                        episodes,
                        configs,
                        seed,
                        label,
                        used,
                        pin=bool(source),
                        corners=corners,
                    ),
                )
            )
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
    given: str | None,
    corners: str = "own",
    architecture: str | None = None,
) -> list[dict[str, Any]]:
    """``--weights RESULTS``: each policy a sweep's results folder keeps, on these starts, into
    ``out/evals/<model>__s<seed>__<sensors>.json`` marked with its training seed, the starts into
    ``out/starts.json``: a results folder that fusion compare and fusion report read as a
    sweep's, for the check on starts that nothing was tuned on. Each file acts under ``given``
    (--rule), or (None) under the rule it records itself, and sees ``corners`` (--corners)."""
    from fusionrl.app.sweep import STARTS, kept_policies
    from fusionrl.evaluation import (
        EvalError,
        configs_digest,
        load_configs,
        save_configs,
    )

    kept = [p for p in kept_policies(results) if architecture in (None, p.model)]
    if not kept:
        raise EvalError(f"--weights {results}: it keeps no policy of {architecture}")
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
        weights = str(policy.weights)
        rule, source = rule_of(given, weights)
        model = policy.model if rule == "greedy" else f"{policy.model}+{rule}"
        if corners == "swapped":
            model = f"{model}{SWAPPED_SUFFIX}"
        for sensor_set in sets:
            records.append(
                _one_record(
                    weights,
                    sensor_set,
                    cfgs,
                    refs,
                    dest=policy.record(out, sensor_set, model=model),
                    meta={
                        "model": model,
                        "train_seed": policy.seed,
                        "run": policy.run,
                        **_rule_meta(source),
                    },
                    skip_existing=skip_existing,
                    seed=seed,
                    arena=arena,
                    device=device,
                    rule=rule,
                    corners=corners,
                    command=_eval_line(
                        weights,
                        sensor_set,
                        None,
                        configs,
                        seed,
                        model,
                        rule,
                        pin=True,
                        corners=corners,
                    ),
                    progress=f"[{i}/{len(kept)}] {policy.run} {sensor_set}: ",
                )
            )
    return records


def _check_architecture(weights: Path, architecture: str) -> None:
    """``--architecture``: the weights file must hold that network (a missing file is left to
    the evaluation, which says so)."""
    from fusionrl.evaluation import EvalError
    from fusionrl.models.weights import WeightsError, load

    if not weights.is_file():
        return
    try:
        load(weights, expect_architecture=architecture)
    except WeightsError as exc:
        raise EvalError(f"--architecture {architecture}: weights file {weights}: {exc}") from exc


def rule_of(given: str | None, weights: str) -> tuple[str, str]:
    """The rule a weights file is evaluated under and its source (``command line``,
    ``weights`` or ``default``; ``fusionrl.core.action_rule.resolve_rule``): ``given`` (--rule)
    when set, else the rule the file records, else greedy. A file that cannot be read is
    left to the evaluation, which says why."""
    from fusionrl.core.action_rule import resolve_rule
    from fusionrl.evaluation import EvalError
    from fusionrl.models.weights import WeightsError, read_action_rule

    recorded = None
    if given is None and Path(weights).is_file():
        try:
            recorded = read_action_rule(weights)
        except WeightsError as exc:
            raise EvalError(f"weights file {weights}: {exc}") from exc
    return resolve_rule(given, recorded)


def _rule_meta(source: str) -> dict[str, str]:
    """A record's ``action_rule_source`` (networks only: the rule applies to nothing else)."""
    return {"action_rule_source": source} if source else {}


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
    corners: str = "own",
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
    result = evaluate(
        policy,
        configs=cfgs,
        sensors=sensors,
        seed=seed,
        arena=arena,
        device=device,
        rule=rule,
        corners=corners,
    )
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
    *,
    pin: bool = False,
    corners: str = "own",
) -> str:
    """The command that reproduces one record (the report lists it beside the table): with
    ``--rule`` where the rule is not greedy or ``pin`` says so (a network's record: its rule
    named, so that the command gives the same record whatever the file records later), and
    ``--corners swapped`` with the ``--seed`` its pairing was drawn from (where not 0)."""
    parts = ["fusion", "eval", "--weights", policy, "--sensors", sensors]
    if rule != "greedy" or pin:
        parts += ["--rule", rule]
    if corners != "own":
        parts += ["--corners", corners]
    if episodes is not None:
        parts += ["--episodes", str(episodes)]
    if configs is not None:
        parts += ["--starts", str(configs)]
    if (policy == "random" or corners != "own") and seed != 0:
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


_SOURCE_WORDS = {
    "command line": "--rule",
    "weights": "recorded in the weights",
    "default": "the default: the weights record none",
}


def _print_summary(record: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    s = record["summary"]
    q = record.get("quality")
    title = f"{record['model']} · sensors {record['sensors']} · {int(s['episodes'])} starts"
    if record.get("action_rule_source"):  # a network: which rule, and who chose it
        source = record["action_rule_source"]
        title += f" · rule {record['action_rule']} ({_SOURCE_WORDS.get(source, source)})"
    if record.get("corners") == "swapped":
        title += f" · corners swapped ({record.get('corner_pairing', 'pairing unknown')})"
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


def starts_command(
    out: Annotated[Path, typer.Option("--out", help="JSON file of the starts (overwritten).")],
    seed: Annotated[int, typer.Option("--seed", help="Seed of the draw.")],
    episodes: Annotated[
        int, typer.Option("--episodes", min=1, help="How many starts (one per episode).")
    ] = 100,
    json_out: JsonOpt = False,
) -> None:
    """Draw fresh start configurations with the arena's own sampler (as an episode's reset
    draws them) into a file for fusion eval --starts and fusion sweep --starts: starts that
    nothing was tuned on. The draw depends on (--episodes, --seed) only; the first k of a
    longer draw equal a draw of k."""
    from fusionrl.evaluation import configs_digest, draw_configs, save_configs

    configs = draw_configs(episodes, seed=seed)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_configs(out, configs, seed=seed)
    digest = configs_digest(configs)
    if json_out:
        typer.echo(
            json.dumps({"starts": str(out), "episodes": episodes, "seed": seed, "digest": digest})
        )
    else:
        typer.echo(f"wrote {episodes} starts (seed {seed}, digest {digest}) to {out}")


def readout_command(
    weights: Annotated[
        list[Path], typer.Option("--weights", help="Weights file(s) to read out (repeatable).")
    ],
    states: Annotated[
        int, typer.Option("--states", min=100, help="Behind states (half fit, half held out).")
    ] = 4000,
    seed: Annotated[int, typer.Option("--seed", help="Seed the states are drawn with.")] = 4321,
    json_out: JsonOpt = False,
) -> None:
    """Held-out accuracy of a linear read-out of "can to the left?" from fc1's features on
    states only the corner lidars see the can in, with and without the corners, and how often
    the policy's Q-values turn it towards the can there."""
    from fusionrl.app.readout import side_readout
    from fusionrl.models import weights as model_weights

    rows = []
    for path in weights:
        try:
            loaded = model_weights.load(path)
        except (OSError, ValueError) as exc:
            typer.echo(f"error: --weights {path}: {exc}", err=True)
            raise typer.Exit(2) from exc
        r = side_readout(model_weights.build(loaded), states=states, seed=seed)
        rows.append({"weights": str(path), "architecture": loaded.architecture, **r.to_dict()})
        if not json_out:
            typer.echo(
                f"{path}: {loaded.architecture}, {r.states} behind states: "
                f"side read-out {r.accuracy:.3f}, without the corners "
                f"{r.accuracy_without_corners:.3f} (majority {r.majority:.3f}); "
                f"turns towards the can {r.turns_towards:.3f}, without the corners "
                f"{r.turns_towards_without_corners:.3f}"
            )
    if json_out:
        typer.echo(json.dumps({"readouts": rows}))


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    app.command("eval")(eval_command)
    app.command("starts")(starts_command)
    app.command("readout")(readout_command)
