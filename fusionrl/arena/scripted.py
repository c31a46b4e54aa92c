"""The scripted controller: a reference policy that knows the true poses (not a learner).

It answers "how good could a policy be here?" beside every evaluation (``fusion eval
scripted``), and can drive a share of the actors' episodes as guided exploration
(``actor.guided_episode_p``). It reads the robot's and the can's poses from the simulator, so it
exists only in simulation; the networks never see what it sees.

The plan: choose the grip pose (the can on the grip spot, a heading on the start's 10-degree
lattice, collision-free), turn to its heading, then slide and drive on the 6 cm lattice and grip.
It is greedy, not a planner: it can stall in a tight spot between the can and a wall, so it may
miss a rare start (2 of 1,200 over seeds 1, 2, 3 and 2024, ``tests/unit/test_arena_reach.py``);
every other start was fetched within 100 steps (median 21.5, 95th percentile 39, longest 55).
"""

from __future__ import annotations

import math

import numpy as np

from fusionrl.arena import world
from fusionrl.arena.vector_backend import VectorBackend

__all__ = ["Controller", "ScriptedDriver", "grip_pose"]

ROT = world.ROTATION_STEP_RAD
HALF_STEP = world.TRANSLATION_STEP_M / 2


def grip_pose(
    robot: np.ndarray, can: np.ndarray, backend: VectorBackend | None = None
) -> tuple[int, np.ndarray]:
    """(rotation steps, target pose): a lattice heading whose grip pose is free, preferring room
    around it (the 6 cm lattice may leave the base up to 3 cm off the pose), then few turns."""
    backend = backend or VectorBackend()
    bearing = math.atan2(can[1] - robot[1], can[0] - robot[0])
    k0 = round(float(world.wrap_angle(bearing - robot[2])) / ROT)
    best: tuple[int, int, np.ndarray] | None = None
    for dk in [0] + [s * d for d in range(1, 19) for s in (1, -1)]:
        k = k0 + dk
        yaw = robot[2] + k * ROT
        pose = np.array(
            [
                can[0] - world.GRIP_OFFSET_M * math.cos(yaw),
                can[1] - world.GRIP_OFFSET_M * math.sin(yaw),
                yaw,
            ]
        )
        c, s = math.cos(yaw), math.sin(yaw)
        around = np.array(
            [
                [pose[0] + c * fx - s * fy, pose[1] + s * fx + c * fy, yaw]
                for fx in (-HALF_STEP, 0.0, HALF_STEP)
                for fy in (-HALF_STEP, 0.0, HALF_STEP)
            ]
        )
        free = ~backend.collides(around, np.tile(can, (9, 1)))
        if free[4] and (best is None or free.sum() > best[0]):
            best = (int(free.sum()), k, pose)
    if best is None:
        raise ValueError(f"no collision-free grip pose for the can at {can}")
    return best[1], best[2]


class Controller:
    """Turn to the grip pose's heading, then slide and drive to it; every move is checked against
    the exact geometry first, and a blocked turn backs away from the can or towards the centre."""

    def __init__(self, robot: np.ndarray, can: np.ndarray, backend: VectorBackend) -> None:
        self.turns, self.target = grip_pose(robot, can, backend)
        self.can = can
        self.backend = backend
        self.escape: list[int] = []
        self.replan = False

    def free(self, robot: np.ndarray, action: int) -> bool:
        cand = world.apply_actions(robot[None], np.array([action]))
        return not self.backend.collides(cand, self.can[None])[0]

    def act(self, robot: np.ndarray) -> int:
        if world.can_distances(robot[None], self.can[None])[0] <= world.DEFAULT_GRIP_TOLERANCE_M:
            return world.GRIP
        if self.escape:
            move = self.escape.pop()
            if self.free(robot, move):
                return move
        if self.replan:
            self.replan = False
            self.turns, self.target = grip_pose(robot, self.can, self.backend)
        if self.turns:
            turn = world.ROTATE_CCW if self.turns > 0 else world.ROTATE_CW
            if self.free(robot, turn):
                return turn
            return self.clear_away(robot)  # one step towards more room, then try again
        c, s = math.cos(robot[2]), math.sin(robot[2])
        dx, dy = self.target[0] - robot[0], self.target[1] - robot[1]
        ex, ey = c * dx + s * dy, -s * dx + c * dy
        for e, plus, minus in sorted(
            [(ey, world.LEFT, world.RIGHT), (ex, world.FORWARD, world.BACKWARD)],
            key=lambda m: -abs(m[0]),
        ):
            if abs(e) > HALF_STEP:
                move = plus if e > 0 else minus
                if self.free(robot, move):
                    return move
        # Blocked on both axes (the can in the way): back off two steps, then plan again from there
        # (the new grip pose faces the can from the robot's side).
        move = self.clear_away(robot)
        self.escape = [move]
        self.replan = True
        return move

    def clear_away(self, robot: np.ndarray) -> int:
        """The free translation that most increases the room to turn: the distance from the
        base's centre to the nearest wall or to the can."""
        best, score = world.GRIP, -math.inf
        for a in (world.FORWARD, world.BACKWARD, world.LEFT, world.RIGHT):
            if not self.free(robot, a):
                continue
            x, y, _ = world.apply_actions(robot[None], np.array([a]))[0]
            room = min(
                world.HALF_X - abs(x),
                world.HALF_Y - abs(y),
                math.hypot(x - self.can[0], y - self.can[1]),
            )
            if room > score:
                best, score = a, room
        return best

    def done(self, action: int, collided: bool) -> None:
        """Count a turn that was carried out."""
        if not collided and action == world.ROTATE_CCW:
            self.turns -= 1
        elif not collided and action == world.ROTATE_CW:
            self.turns += 1


class ScriptedDriver:
    """One :class:`Controller` per arena of a batch: start one per episode, ask, report back."""

    def __init__(self, num_envs: int, backend: VectorBackend | None = None) -> None:
        self.backend = backend or VectorBackend()
        self.controllers: list[Controller | None] = [None] * num_envs

    def start(self, i: int, robot: np.ndarray, can: np.ndarray) -> None:
        """A new episode in arena ``i`` from these poses (world frame)."""
        self.controllers[i] = Controller(
            np.asarray(robot, float), np.asarray(can, float), self.backend
        )

    def act(self, i: int, robot: np.ndarray) -> int:
        ctrl = self.controllers[i]
        if ctrl is None:
            raise ValueError(f"arena {i}: no episode started (call start first)")
        return ctrl.act(np.asarray(robot, float))

    def done(self, i: int, action: int, collided: bool) -> None:
        """What arena ``i`` did this step (any action, the controller's or not)."""
        ctrl = self.controllers[i]
        if ctrl is not None:
            ctrl.done(int(action), bool(collided))
