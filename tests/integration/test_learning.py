"""Learning works: the shipped recipe, trained briefly, fetches the can where standing still
cannot.

The recipe is the ``local`` preset's (the one ``make run`` trains with) less its large-margin
loss on the scripted controller's actions, in ``fusion probe``'s
single process with its exact acting/learning ratio, so the result depends on the code and the
seed, not on the machine's speed. The probe runs the shipped steps, the ones ``fusion train``'s
actors and learner loop over (``fusionrl.actors.acting.ActorStep``,
``fusionrl.learner.step.Learner``; tests/unit/test_one_step.py holds that there is no other). It
trains the first 10,000 updates of that run's 35,000 (its epsilon and learning-rate schedules),
about a minute on one core. It is judged on 50 fixed starts drawn for this test (not the shipped
100), beside standing still on the same starts: the final distance from the can to the grip spot
(Fig. 6's measure), the share of episodes that end within 10 cm, and grips. Returns are not the
criterion at this budget: the policy is bimodal (most episodes fetch the can, the rest wander), so
the median return still moves a lot from one evaluation to the next.

It fails when learning is broken: a target with the wrong sign, actions stored under the wrong
index, or n-step returns that run across a grip or an episode's end leave the policy near
random (measured by breaking each on purpose: docs/learning.md, "The learning test").
"""

from __future__ import annotations

import numpy as np
import pytest

from fusionrl.app.probe import ProbeResult, probe
from fusionrl.arena import world
from fusionrl.core.config import load_settings
from fusionrl.evaluation import draw_configs

pytestmark = pytest.mark.integration

UPDATES = 10_000
STARTS = 50
STARTS_SEED = 4242


def test_a_short_training_fetches_the_can_where_standing_still_does_not() -> None:
    # the margin off: on the controller's demonstrations it teaches by imitation alone, and a
    # policy trained with it grips even when the TD target's sign is wrong (the margin's own
    # loss and gradient: tests/unit/test_demonstrations.py)
    settings = load_settings(preset="local", overrides={"learner": {"demo_margin_weight": 0.0}})
    done: list[ProbeResult] = []
    records = list(
        probe(
            settings,
            updates=UPDATES,
            eval_every=UPDATES,
            eval_episodes=STARTS,
            eval_seed=STARTS_SEED,
            seed=0,
            result=done,
        )
    )
    final = records[-1]
    configs = draw_configs(STARTS, STARTS_SEED)
    start_distance = world.can_distances(configs[:, :3], configs[:, 3:])
    still_within = float(np.mean(start_distance <= 0.10))
    # standing still ends where it started (its within-10-cm share is the starts' own); the
    # trained policy ends closer, within 10 cm in a quarter of the episodes at least, and grips
    # (at this budget, measured on the shipped steps: 38% within, 20% grips, median final
    # distance 0.65 m against 1.24 m at the start, with advantage alpha 0.95; random actions:
    # about 2% within and 1.5% grips; docs/learning.md, "The learning test")
    assert final["median_final_distance_m"] < 0.8 * float(np.median(start_distance)), final
    assert final["within_10cm"] >= still_within + 0.25, final
    assert final["success_rate"] >= 0.06, final  # standing still never grips
    assert done and done[0].record == final
