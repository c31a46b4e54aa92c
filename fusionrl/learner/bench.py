"""``fusion bench learner``: updates/s of the double-DQN step and inference samples/s.

Honest by construction: every figure comes after a warm-up, from several timed rounds, and is
reported as the best round with the median and all rounds beside it (the machine may be shared).
One "update" is exactly what the learner does per minibatch:
:meth:`fusionrl.learner.step.Learner.step` with the default settings
(:func:`fusionrl.learner.rules.dqn_update`: online forward on s and s', target forward on s',
pseudo-Huber loss, backward, RMSProp step; then :func:`fusionrl.learner.rules.soft_update`). The
batch is synthetic (random ranges, all sensors present); the speed of these networks does not depend
on the values.
"""

from __future__ import annotations

import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import torch

from fusionrl.core.config import LearnerConfig
from fusionrl.learner.rules import Batch
from fusionrl.learner.step import Learner
from fusionrl.models import ARCHITECTURES, parameter_count, takes_prev_action

_BATCH_SIZE: int = LearnerConfig.model_fields["batch_size"].default


def synthetic_batch(
    batch_size: int,
    device: torch.device,
    seed: int = 0,
    demo_share: float = 0.0,
    *,
    privileged: bool = False,
    prev_action: bool = False,
) -> Batch:
    """A fixed random minibatch in metres (URG-04LX range 0.02-5.6 m), 10% terminated, and
    where ``demo_share`` > 0 that share of it marked as demonstrations (at least one); with
    ``privileged`` every row carries the simulator's view of the can (``can_robot``, up to
    2 m away), as the actors send it to a recipe whose losses read it; with ``prev_action``
    random previous actions of s and s' (0..7), for a network that reads them."""
    g = torch.Generator().manual_seed(seed)
    b = batch_size

    def scans() -> torch.Tensor:
        return (torch.rand(b, 3, 128, generator=g) * 5.58 + 0.02).to(device)

    return Batch(
        scans=scans(),
        present=torch.ones(b, 3, dtype=torch.bool, device=device),
        action=torch.randint(0, 7, (b,), generator=g).to(device),
        reward=torch.randn(b, generator=g).to(device),
        next_scans=scans(),
        next_present=torch.ones(b, 3, dtype=torch.bool, device=device),
        terminated=(torch.rand(b, generator=g) < 0.1).to(device),
        truncated=torch.zeros(b, dtype=torch.bool, device=device),
        demo=_demo_marks(b, demo_share, g, device),
        can_robot=((torch.rand(b, 2, generator=g) * 4.0 - 2.0).to(device) if privileged else None),
        prev_action=torch.randint(0, 8, (b,), generator=g).to(device) if prev_action else None,
        next_prev_action=(
            torch.randint(0, 8, (b,), generator=g).to(device) if prev_action else None
        ),
    )


def _demo_marks(
    b: int, share: float, g: torch.Generator, device: torch.device
) -> torch.Tensor | None:
    if share <= 0:
        return None
    marks = torch.rand(b, generator=g) < share
    marks[0] = True
    return marks.to(device)


def _rounds(
    fn: Callable[[], object], *, per_round: int, rounds: int, warmup: int, sync: Callable[[], None]
) -> list[float]:
    """Seconds per call of ``fn`` for each timed round, after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    sync()
    out = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(per_round):
            fn()
        sync()
        out.append((time.perf_counter() - t0) / per_round)
    return out


def _summary(seconds: list[float], per_call: int = 1) -> dict[str, Any]:
    rates = sorted((per_call / s for s in seconds), reverse=True)
    return {
        "best": round(rates[0], 1),
        "median": round(statistics.median(rates), 1),
        "worst": round(rates[-1], 1),
        "rounds": [round(r, 1) for r in rates],
    }


def update_flops(architecture: str, batch_size: int, config: LearnerConfig | None = None) -> int:
    """Floating-point operations of one update, counted by torch's FlopCounterMode."""
    from torch.utils.flop_counter import FlopCounterMode

    update, _ = learner_step(architecture, batch_size, torch.device("cpu"), config=config)
    with FlopCounterMode(display=False) as counter:
        update()
    return int(counter.get_total_flops())


def reference_gemm_gflops(device: torch.device, size: int = 1024, reps: int = 10) -> float:
    """GFLOP/s of a size^3 float32 matrix product: what these cores reach on pure arithmetic.

    An update's arithmetic limit is its FLOP count over this rate; the bench reports how close
    each architecture gets to it.
    """
    g = torch.Generator().manual_seed(0)
    a = torch.rand(size, size, generator=g).to(device)
    b = torch.rand(size, size, generator=g).to(device)
    out = torch.empty(size, size, device=device)
    torch.mm(a, b, out=out)  # warm-up
    best = float("inf")
    for _ in range(reps):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t0 = time.perf_counter()
        torch.mm(a, b, out=out)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        best = min(best, time.perf_counter() - t0)
    return 2.0 * size**3 / best / 1e9


# The batches' share of demonstrations with 25% guided episodes (learner/demo_share in the
# local preset's runs: 0.077-0.079, docs/learning.md); the bench marks as many.
DEMO_SHARE = 0.08


def learner_step(
    architecture: str,
    batch_size: int,
    device: torch.device,
    tau: float = 0.005,
    *,
    config: LearnerConfig | None = None,
) -> tuple[Callable[[], None], torch.nn.Module]:
    """(one learner update as a call, its online network): :meth:`Learner.step` on a fixed
    synthetic batch, what the bench times and ``--profile`` profiles. Without ``config``:
    double DQN with the default settings and a soft target; with it (a preset's learner
    settings, ``--set``): that recipe's update (advantage learning, the margin loss on
    :data:`DEMO_SHARE` demonstrations where its weight is set, ...)."""
    if config is None:
        cfg = LearnerConfig(architecture=architecture, batch_size=batch_size, target_tau=tau)
    else:
        cfg = config.model_copy(update={"architecture": architecture, "batch_size": batch_size})
    cfg = cfg.model_copy(update={"seed": 0})
    learner = Learner(cfg, device=device)
    demos = DEMO_SHARE if cfg.demo_margin_weight > 0 else 0.0
    batch = synthetic_batch(
        batch_size,
        device,
        demo_share=demos,
        privileged=cfg.privileged,
        prev_action=cfg.takes_prev_action,
    )

    def update() -> None:
        learner.step(batch)

    return update, learner.state.online


def bench_architecture(
    architecture: str,
    *,
    batch_size: int,
    device: torch.device,
    rounds: int,
    per_round: int,
    warmup: int,
    inference_batches: tuple[int, ...],
    tau: float = 0.005,
    config: LearnerConfig | None = None,
) -> dict[str, Any]:
    """Time the full update and batched no-grad inference of one architecture."""

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    update, online = learner_step(architecture, batch_size, device, tau, config=config)
    cpu0 = time.process_time()
    upd = _rounds(update, per_round=per_round, rounds=rounds, warmup=warmup, sync=sync)
    cpu_per_update = (time.process_time() - cpu0) / (warmup + rounds * per_round)
    flops = update_flops(architecture, batch_size, config)
    result: dict[str, Any] = {
        "parameters": parameter_count(online),
        "updates_per_s": _summary(upd),
        "ms_per_update_best": round(min(upd) * 1e3, 3),
        # CPU (all threads) per update over warm-up and rounds: beside a run's learner, whose
        # CPU seconds over its updates the supervisor's figures give (docs/models.md)
        "cpu_ms_per_update": round(cpu_per_update * 1e3, 3),
        "mflop_per_update": round(flops / 1e6, 1),
        "gflop_per_s_best": round(flops / min(upd) / 1e9, 1),
        "inference_samples_per_s": {},
    }
    net = online.eval()
    for b in inference_batches:
        x = synthetic_batch(b, device, seed=1, prev_action=takes_prev_action(net))

        def infer(x: Batch = x) -> None:
            with torch.no_grad():
                net(x.scans, x.present, *(() if x.prev_action is None else (x.prev_action,)))

        secs = _rounds(infer, per_round=per_round, rounds=rounds, warmup=warmup // 2, sync=sync)
        result["inference_samples_per_s"][str(b)] = _summary(secs, per_call=b)
    return result


def profile_update(
    architecture: str,
    *,
    batch_size: int = _BATCH_SIZE,
    device: torch.device | None = None,
    threads: int = 2,
    updates: int = 50,
    warmup: int = 100,
    rows: int = 25,
    config: LearnerConfig | None = None,
) -> str:
    """torch.profiler's table of one architecture's update: aten calls by self time.

    The same update as :func:`bench_architecture` (``Learner.step``), after a
    warm-up; the table's per-call times include the profiler's own overhead (a few us a call).
    """
    from torch.profiler import ProfilerActivity, profile

    torch.set_num_threads(threads)
    dev = device or torch.device("cpu")
    update, _ = learner_step(architecture, batch_size, dev, config=config)
    for _ in range(warmup):
        update()
    activities = [ProfilerActivity.CPU]
    if dev.type == "cuda":
        activities.append(ProfilerActivity.CUDA)
    with profile(activities=activities) as prof:
        for _ in range(updates):
            update()
    sort = "self_cuda_time_total" if dev.type == "cuda" else "self_cpu_time_total"
    table = prof.key_averages().table(sort_by=sort, row_limit=rows)
    return f"{architecture}: {updates} updates, batch {batch_size}, {threads} threads\n{table}"


def run_bench(
    *,
    architectures: tuple[str, ...] = ARCHITECTURES,
    threads: int = 2,
    batch_size: int = _BATCH_SIZE,
    device: str = "cpu",
    rounds: int = 7,
    per_round: int = 40,
    warmup: int = 30,
    inference_batches: tuple[int, ...] = (64, 256),
    progress: Callable[[str], None] | None = None,
    config: LearnerConfig | None = None,
    recipe: str = "default",
) -> dict[str, Any]:
    """Benchmark every architecture; returns one JSON-ready dict. ``config``: the learner
    settings whose update is timed (None: the defaults' double DQN); ``recipe`` says which."""
    torch.set_num_threads(threads)
    dev = torch.device("cuda" if device == "auto" and torch.cuda.is_available() else device)
    if device == "auto" and dev.type != "cuda":
        dev = torch.device("cpu")
    say = progress or (lambda _m: None)
    out: dict[str, Any] = {
        "bench": "learner",
        "recipe": recipe,
        "device": str(dev),
        "threads": torch.get_num_threads(),
        "batch_size": batch_size,
        "rounds": rounds,
        "updates_per_round": per_round,
        "torch": torch.__version__,
        "python": sys.version.split()[0],
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_avg_1m_before": round(os.getloadavg()[0], 2),
        "reference_gemm_gflop_per_s": round(reference_gemm_gflops(dev), 1),
        "architectures": {},
    }
    for arch in architectures:
        say(f"bench learner: {arch} ...")
        r = bench_architecture(
            arch,
            batch_size=batch_size,
            device=dev,
            rounds=rounds,
            per_round=per_round,
            warmup=warmup,
            inference_batches=inference_batches,
            config=config,
        )
        # the arithmetic limit: the update's FLOPs at the reference GEMM's rate
        limit = out["reference_gemm_gflop_per_s"] * 1e9 / (r["mflop_per_update"] * 1e6)
        r["arithmetic_limit_updates_per_s"] = round(limit, 1)
        r["fraction_of_arithmetic_limit"] = round(r["updates_per_s"]["best"] / limit, 3)
        out["architectures"][arch] = r
        say(
            f"  {arch}: {r['updates_per_s']['best']:.0f} updates/s best "
            f"(median {r['updates_per_s']['median']:.0f}), "
            + ", ".join(
                f"B={b}: {v['best']:.0f} samples/s" for b, v in r["inference_samples_per_s"].items()
            )
        )
    out["load_avg_1m_after"] = round(os.getloadavg()[0], 2)
    return out
