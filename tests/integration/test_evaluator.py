"""The evaluator process over real zenoh: it evaluates the newest weights at each multiple of its
period, publishes the learning curve on stats/evaluator/<id>, and keeps the best weights."""

from __future__ import annotations

import json
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import pytest

from fusionrl.core.config import load_settings
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session

pytestmark = pytest.mark.integration


def test_the_evaluator_scores_each_period_and_keeps_the_best(
    router_endpoint: str, tmp_path: Path
) -> None:
    from fusionrl.actors.evaluator_process import run_evaluator
    from fusionrl.learner.learner import WeightsPublisher
    from fusionrl.models import make_q_network
    from fusionrl.models import weights as model_weights

    run = f"ev-{uuid.uuid4().hex[:6]}"
    best = tmp_path / "best.safetensors"
    settings = load_settings(
        None,
        {
            "zenoh": {"run": run, "connect": (router_endpoint,)},
            "evaluator": {
                "period_updates": 1000,
                "episodes": 6,
                "best_path": str(best),
                "sensors": ["all", "robot"],
            },
        },
    )
    keys = Keys(run)
    records: list[dict[str, Any]] = []
    stop = threading.Event()
    with open_session(settings.zenoh) as session:
        sub = session.declare_subscriber(
            keys.stats("evaluator", "evaluator"),
            lambda s: records.append(json.loads(s.payload.to_bytes())),
        )
        publisher = WeightsPublisher(session, keys)
        worker = threading.Thread(target=run_evaluator, args=(settings,), kwargs={"stop": stop})
        worker.start()
        try:
            net = make_q_network("late-acc", seed=0)

            def publish_and_wait(version: int, step: int, expect: bool) -> None:
                publisher.publish(
                    model_weights.to_bytes(
                        net, architecture="late-acc", version=version, learner_step=step
                    )
                )
                deadline = time.monotonic() + (30 if expect else 3)
                while time.monotonic() < deadline:
                    if any(r.get("evaluator/learner_step") == step for r in records):
                        return
                    time.sleep(0.1)

            publish_and_wait(1, 500, True)  # the first weights seen: evaluated (period 0)
            publish_and_wait(2, 1000, True)  # a new period
            publish_and_wait(3, 1500, False)  # the same period as 1000: not again
            publish_and_wait(4, 2300, True)  # period 2
        finally:
            stop.set()
            worker.join(timeout=30)
            publisher.close()
            sub.undeclare()
    steps = sorted({r["evaluator/learner_step"] for r in records})
    # 500 is the first weights seen (period 0); 1500 is in the same period as 1000: not again
    assert steps == [500, 1000, 2300], steps
    last = [r for r in records if r["evaluator/learner_step"] == 2300][-1]
    for key in ("success_rate", "within_10cm", "median_return", "normalised_score"):
        assert isinstance(last[f"evaluator/{key}"], float)
        # the further sensor set, the robot's lidar alone, has its own figures
        assert isinstance(last[f"evaluator/robot/{key}"], float)
    assert 0.0 <= last["evaluator/robot/within_10cm"] <= 1.0
    assert not any(k.startswith("evaluator/robot+") for k in last)
    assert last["evaluator/episodes"] == 6
    assert last["evaluator/scripted_median_return"] > last["evaluator/random_median_return"]
    # the same network every time: the first evaluation stays the best, and its file is kept
    assert last["evaluator/best_learner_step"] == 500
    assert model_weights.load(best).learner_step == 500
