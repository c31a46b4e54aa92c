"""The evaluator process: learning curves while training (``fusion evaluator``).

It takes the learner's newest weights (``weights`` and ``weights/latest``, as an actor does)
and, each time the learner's step passes a multiple of ``evaluator.period_updates``, runs them
greedily from a fixed set of ``evaluator.episodes`` starts drawn once with
``evaluator.seed``. Each result (success rate, share within 10 cm, median return, the
normalised score against random and the scripted controller on the same starts) is published
on ``stats/evaluator/<id>`` (``fusion monitor``, ``stats.jsonl``) and written to TensorBoard.
With ``evaluator.best_path`` it keeps the weights that scored best (grips plus share within
10 cm): DQN's greedy policy swings between evaluations, and this is the run's policy, chosen on
the evaluator's starts and judged on others (``fusion train``'s final evaluation).
It never slows the learner: it runs in its own process and skips checkpoints it was too slow for.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from typing import Any

from fusionrl.core.config import Settings
from fusionrl.core.lifecycle import stop_on_signals

__all__ = ["run_evaluator"]

log = logging.getLogger(__name__)


def run_evaluator(settings: Settings, *, stop: threading.Event | None = None) -> dict[str, Any]:
    """Evaluate the newest weights at every ``period_updates`` until stopped; returns the last
    record (or ``{}`` when no evaluation ran)."""
    import torch

    from fusionrl.actors.weights_client import WeightsClient
    from fusionrl.core.keys import Keys
    from fusionrl.core.session import open_session
    from fusionrl.core.stats import Announcer
    from fusionrl.evaluation import draw_configs, evaluate, quality, references
    from fusionrl.models import weights as model_weights

    cfg = settings.evaluator
    stop = stop or threading.Event()
    stop_on_signals(stop)
    torch.set_num_threads(1)
    keys = Keys(settings.zenoh.run)
    configs = draw_configs(cfg.episodes, cfg.seed)
    refs = references(configs, seed=cfg.seed, arena=settings.arena)
    writer = None
    if cfg.tensorboard_dir:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=cfg.tensorboard_dir)
    record: dict[str, Any] = {}
    last_due = -1
    best: tuple[float, float] | None = None
    best_step: int | None = None
    with open_session(settings.zenoh) as session:
        announcer = Announcer(session, keys, role="evaluator", ident=cfg.ident)
        decode = functools.partial(
            model_weights.from_bytes, expect_architecture=settings.learner.architecture
        )
        client = WeightsClient(session, keys, decode=decode, poll_period_s=2.0)
        newest: Any = None
        try:
            while not stop.is_set():
                if (got := client.take()) is not None:
                    newest = got[0]
                due = -1 if newest is None else int(newest.learner_step) // cfg.period_updates
                if newest is None or due <= last_due or newest.learner_step == 0:
                    if announcer.due(5.0) and record:
                        announcer.publish(record)  # the newest result stays visible
                    stop.wait(0.2)
                    continue
                last_due = due
                t0 = time.monotonic()
                first, *others = cfg.sensors
                q = quality(
                    evaluate(newest, configs=configs, sensors=first, arena=settings.arena), refs
                )
                record = {
                    "evaluator/learner_step": int(newest.learner_step),
                    "evaluator/weights_version": int(newest.version),
                    "evaluator/episodes": cfg.episodes,
                    **_figures("evaluator", q),
                    "evaluator/random_median_return": q["random_median_return"],
                    "evaluator/scripted_median_return": q["scripted_median_return"],
                    "evaluator/stand_still_median_return": q["stand_still_median_return"],
                }
                for sensors in others:  # e.g. a refined student on the robot's lidar alone
                    result = evaluate(
                        newest, configs=configs, sensors=sensors, arena=settings.arena
                    )
                    record.update(_figures(f"evaluator/{sensors}", quality(result, refs)))
                record["evaluator/eval_s"] = round(time.monotonic() - t0, 2)
                score = (q["success_rate"] + q["within_10cm"], q["median_return"])
                if cfg.best_path and (best is None or score > best):
                    best = score
                    model_weights.save(
                        cfg.best_path,
                        model_weights.build(newest),
                        architecture=newest.architecture,
                        version=int(newest.version),
                        learner_step=int(newest.learner_step),
                    )
                    record["evaluator/best_learner_step"] = int(newest.learner_step)
                elif best_step is not None:
                    record["evaluator/best_learner_step"] = best_step
                best_step = record.get("evaluator/best_learner_step")
                announcer.publish(record)
                log.info(
                    "step %d: success %.0f%%, within 10 cm %.0f%%, median return %.2f, score %.2f",
                    newest.learner_step,
                    100 * q["success_rate"],
                    100 * q["within_10cm"],
                    q["median_return"],
                    q["normalised_score"],
                )
                if writer is not None:
                    for k, v in record.items():
                        writer.add_scalar(k, v, int(newest.learner_step))
                    writer.flush()
        finally:
            client.close()
            announcer.close()
            if writer is not None:
                writer.close()
    return record


def _figures(prefix: str, q: dict[str, Any]) -> dict[str, Any]:
    """One sensor set's learning-curve figures under ``prefix`` (docs/stats.md, evaluator)."""
    names = (
        "success_rate",
        "within_10cm",
        "median_return",
        "normalised_score",
        "median_final_distance_m",
    )
    return {f"{prefix}/{name}": q[name] for name in names}
