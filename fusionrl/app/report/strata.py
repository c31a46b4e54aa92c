"""The starts by what the robot's own lidar sees at the start: where fusion should matter.

The paper fuses the corner lidars because the robot's 180 degree lidar does not always see the
can ("the single-sensor models often miss the cases that the can is behind the robot",
Sec. V-B). Each start falls in one stratum:

- ``seen``: at least one of the robot lidar's 128 beams ends on the can (its scan with the can
  differs from its scan with the can taken away);
- ``hidden``: the can's centre lies in the lidar's field of view (within 90 degrees of the
  heading) but no beam ends on it: a corner sensor's housing shadows it, or it falls between
  two beams (1.4 degrees apart);
- ``behind``: outside the field of view and no beam ends on it.

On the shipped 100 starts 29 are seen and 71 behind, and none of 3,000 random starts is hidden:
a can that fits the arena is never far enough to slip between beams, nor behind a housing. The
stratum stays, for another arena or lidar. The geometry and the lidar are the arena's own
(``fusionrl.arena``: the vector backend's ray caster, the lidar's pose and field of view from
``world``).
"""

from __future__ import annotations

from typing import Final

import numpy as np

__all__ = ["STRATA", "start_strata"]

STRATA: Final = ("seen", "hidden", "behind")
_AWAY: Final = 1_000.0  # metres: a can placed here is beyond every wall, so no beam ends on it


def start_strata(configs: np.ndarray) -> np.ndarray:
    """(n,) the stratum of each start (rows robot x, y, yaw, can x, y), one of :data:`STRATA`."""
    from fusionrl.arena import make_backend, world

    configs = np.asarray(configs, dtype=np.float64)
    robot, can = configs[:, :3], configs[:, 3:5]
    backend = make_backend("vector")
    try:
        with_can = backend.scan(robot, can)[:, 0]
        without = backend.scan(robot, np.full_like(can, _AWAY))[:, 0]
    finally:
        backend.close()
    seen = np.any(with_can < without, axis=1)
    lidar = world.sensor_poses(robot)[:, 0]  # (n, 3): x, y, heading of the robot's lidar
    bearing = world.wrap_angle(
        np.arctan2(can[:, 1] - lidar[:, 1], can[:, 0] - lidar[:, 0]) - lidar[:, 2]
    )
    in_view = np.abs(bearing) <= world.FOV_RAD / 2
    return np.where(seen, "seen", np.where(in_view, "hidden", "behind"))
