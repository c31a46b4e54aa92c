"""The starts by what the robot's lidar sees (fusionrl/app/report/strata.py), on hand-built
starts."""

from __future__ import annotations

import math

import numpy as np

from fusionrl.app.report.strata import STRATA, start_strata
from fusionrl.evaluation import load_configs


def test_strata_of_hand_built_starts() -> None:
    configs = np.array(
        [
            [0.0, 0.0, 0.0, 0.8, 0.0],  # the can straight ahead: seen
            [0.0, 0.0, 0.0, -0.8, 0.0],  # straight behind: behind
            [0.0, 0.0, math.pi, -0.8, 0.0],  # turned round: seen
            [0.0, 0.0, math.pi / 2, 0.8, 0.0],  # to the right of a robot facing +y: behind
            [0.0, -0.2, math.pi / 2, 0.5, 0.7],  # ahead and to the right, within 90 degrees: seen
            # in the field of view but beyond the wall in front: no beam reaches it
            [0.0, 0.0, 0.0, 3.0, 0.0],
        ]
    )
    assert start_strata(configs).tolist() == [
        "seen",
        "behind",
        "seen",
        "behind",
        "seen",
        "hidden",
    ]


def test_every_shipped_start_has_a_stratum() -> None:
    strata = start_strata(load_configs())
    assert len(strata) == 100 and set(strata.tolist()) <= set(STRATA)
    # the robot's 180 degree lidar sits on the base's front face: it misses most cans
    assert 10 < int(np.sum(strata == "seen")) < 60
