"""The paper's unreliable wireless (Sec. III, V-C): remote sensors offline, single rays lost.

The two corner lidars reach the robot over WiFi through Raspberry Pis; a scan can be missing for
a whole episode (a sensor down) or for one step (a lost packet), and the real Hokuyos return no
echo on some materials (Sec. VI: "missing values ... set to 0"). An offline sensor reads all
zeros and its ``present`` flag is False; the robot's own lidar (sensor 0) is wired and always
present. A dropped ray reads 0, on any sensor.

A probability of 0 draws nothing from the generator, so turning faults off leaves the random
stream, and with it every seeded episode, exactly as without this module.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from fusionrl.arena import world
from fusionrl.core.config import ArenaConfig


class SensorFaults:
    """Per-arena fault state for K arenas; :meth:`apply` turns clean readings into observations."""

    def __init__(self, config: ArenaConfig, num_envs: int) -> None:
        self.episode_p = config.sensor_offline_episode_p
        self.step_p = config.sensor_offline_step_p
        self.ray_p = config.ray_dropout_p
        self.offline_episode = np.zeros((num_envs, world.NUM_SENSORS - 1), dtype=bool)

    def new_episodes(self, rng: np.random.Generator, rows: npt.NDArray[np.int64]) -> None:
        """Draw which remote sensors are down for the whole of the episodes starting in ``rows``."""
        if self.episode_p > 0 and rows.size:
            draw = rng.random((rows.size, world.NUM_SENSORS - 1))
            self.offline_episode[rows] = draw < self.episode_p
        else:
            self.offline_episode[rows] = False

    def apply(
        self,
        rng: np.random.Generator,
        readings: npt.NDArray[np.float32],
        rows: npt.NDArray[np.int64] | None = None,
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
        """(scans, present) for ``readings`` (n,3,128) of the arenas ``rows`` (default: all K).

        Modifies ``readings`` in place and returns it.
        """
        offline = self.offline_episode if rows is None else self.offline_episode[rows]
        n = readings.shape[0]
        present = np.ones((n, world.NUM_SENSORS), dtype=bool)
        present[:, 1:] = ~offline
        if self.step_p > 0:
            present[:, 1:] &= rng.random((n, world.NUM_SENSORS - 1)) >= self.step_p
        if self.ray_p > 0:
            readings[rng.random(readings.shape) < self.ray_p] = world.NO_ECHO
        if not present.all():
            readings[~present] = world.NO_ECHO
        return readings, present
