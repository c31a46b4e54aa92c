"""The episode rules of :mod:`fusionrl.arena.world`, applied to K arenas on any backend.

Both the single env (K = 1, either backend) and :class:`fusionrl.arena.env.VectorArena` (K arenas
on the vector backend) step through :class:`ArenaBatch`, so the rules exist once.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from fusionrl.arena import world
from fusionrl.arena.faults import SensorFaults
from fusionrl.arena.vector_backend import VectorBackend, placement_problem
from fusionrl.arena.world import Backend, BoolArray, FloatArray
from fusionrl.core.config import ArenaConfig

BACKENDS = ("pybullet", "vector")


def _make_pybullet() -> Backend:
    from fusionrl.arena.pybullet_backend import PybulletBackend  # pybullet loads only when asked

    return PybulletBackend()


_FACTORIES: dict[str, Callable[[], Backend]] = {
    "pybullet": _make_pybullet,
    "vector": VectorBackend,
}


def make_backend(name: str) -> Backend:
    """The backend called ``name`` (one of :data:`BACKENDS`)."""
    if name not in _FACTORIES:
        raise ValueError(f"backend: unknown backend {name!r}; known: {', '.join(BACKENDS)}")
    return _FACTORIES[name]()


@dataclass
class ArenaStep:
    """Per-arena outcome of one step (all arrays of length K)."""

    reward: npt.NDArray[np.float32]
    terminated: BoolArray
    truncated: BoolArray
    distance: FloatArray
    success: BoolArray
    collision: BoolArray


class ArenaBatch:
    """State and rules of K arenas: poses, episode clocks, sensor faults."""

    def __init__(self, backend: Backend, num_envs: int, config: ArenaConfig) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs: need at least 1 arena, got {num_envs}")
        self.backend = backend
        self.num_envs = num_envs
        self.config = config
        self.grip_tolerance_m = config.grip_tolerance_m
        self.grip_feedback_reach_m = config.grip_feedback_reach_m
        self.failed_grip_penalty = config.failed_grip_penalty
        self.max_episode_steps = config.max_episode_steps
        self.robot = np.zeros((num_envs, 3))
        self.can = np.zeros((num_envs, 2))
        self.elapsed_steps = np.zeros(num_envs, dtype=np.int64)
        self.faults = SensorFaults(config, num_envs)
        self.last_readings = np.zeros((num_envs, world.NUM_SENSORS, world.NUM_BEAMS), np.float32)

    # --- resets -----------------------------------------------------------------------------------
    def reset_rows(
        self,
        rng: np.random.Generator,
        rows: npt.NDArray[np.int64],
        options: dict[str, Any] | None = None,
    ) -> None:
        """Start new episodes in ``rows``: placed as ``options`` say, else drawn collision-free."""
        if options and ("robot" in options or "can" in options):
            robot, can = self._placement(options, rows.size)
        else:
            robot, can = self._sample(rng, rows.size)
        self.robot[rows] = robot
        self.can[rows] = can
        self.elapsed_steps[rows] = 0
        self.faults.new_episodes(rng, rows)

    def _sample(self, rng: np.random.Generator, n: int) -> tuple[FloatArray, FloatArray]:
        robot = np.empty((n, 3))
        can = np.empty((n, 2))
        todo = np.arange(n)
        while todo.size:
            r, c = world.sample_uniform_states(rng, todo.size)
            ok = ~self.backend.collides(r, c)
            robot[todo[ok]] = r[ok]
            can[todo[ok]] = c[ok]
            todo = todo[~ok]
        return robot, can

    def _placement(self, options: dict[str, Any], n: int) -> tuple[FloatArray, FloatArray]:
        if "robot" not in options or "can" not in options:
            raise ValueError(
                f"reset options: give both 'robot' and 'can', got only {sorted(options)}"
            )
        robot = np.asarray(options["robot"], dtype=np.float64).reshape(-1, 3)
        can = np.asarray(options["can"], dtype=np.float64).reshape(-1, 2)
        if robot.shape[0] != n or can.shape[0] != n:
            raise ValueError(
                f"reset options: need {n} robot poses (x, y, yaw) and {n} can positions (x, y), "
                f"got robot {np.shape(options['robot'])} and can {np.shape(options['can'])}"
            )
        if not (np.isfinite(robot).all() and np.isfinite(can).all()):
            raise ValueError(f"reset options: non-finite placement robot={robot} can={can}")
        robot = robot.copy()
        robot[:, 2] = world.wrap_angle(robot[:, 2])
        bad = self.backend.collides(robot, can)
        for i in np.flatnonzero(bad):
            why = placement_problem(robot[i], can[i]) or "the placement collides"
            raise ValueError(
                f"reset options: robot (x, y, yaw)={_fmt(robot[i])} with can "
                f"(x, y)={_fmt(can[i])}: {why}"
            )
        return robot, can

    # --- observing and stepping -------------------------------------------------------------
    def observe(
        self, rng: np.random.Generator, rows: npt.NDArray[np.int64] | None = None
    ) -> tuple[npt.NDArray[np.float32], BoolArray]:
        """(scans (n,3,128) float32 metres, present (n,3) bool) of ``rows`` (default all)."""
        robot = self.robot if rows is None else self.robot[rows]
        can = self.can if rows is None else self.can[rows]
        readings = world.ranges_to_readings(self.backend.scan(robot, can))
        if rows is None:
            self.last_readings[:] = readings
        else:
            self.last_readings[rows] = readings
        return self.faults.apply(rng, readings, rows)

    def step(self, actions: npt.ArrayLike) -> ArenaStep:
        """Apply one action per arena (Sec. V rules); the caller observes afterwards."""
        a = np.asarray(actions)
        if a.shape != (self.num_envs,) or not np.issubdtype(a.dtype, np.integer):
            a = _as_actions(a, self.num_envs)
        if a.size and (a.min() < 0 or a.max() >= world.NUM_ACTIONS):
            raise ValueError(f"actions: each must be in 0..{world.NUM_ACTIONS - 1}, got {a}")
        moving = a != world.GRIP
        collision = np.zeros(self.num_envs, dtype=bool)
        idx = np.flatnonzero(moving)
        if idx.size:
            cand = world.apply_actions(self.robot[idx], a[idx])
            hit = self.backend.collides(cand, self.can[idx])
            collision[idx] = hit
            self.robot[idx[~hit]] = cand[~hit]
        distance = world.can_distances(self.robot, self.can)
        grip = ~moving
        success = grip & (distance <= self.grip_tolerance_m)
        if self.grip_feedback_reach_m > 0 and grip.any():
            success |= grip & self._reaches(np.flatnonzero(grip))
        penalty = collision | (grip & ~success) if self.failed_grip_penalty else collision
        reward = np.where(penalty, world.COLLISION_REWARD, world.distance_rewards(distance))
        self.elapsed_steps += 1
        truncated = ~success & (self.elapsed_steps >= self.max_episode_steps)
        return ArenaStep(
            reward=reward.astype(np.float32),
            terminated=success,
            truncated=truncated,
            distance=distance,
            success=success,
            collision=collision,
        )

    def _reaches(self, rows: npt.NDArray[np.int64]) -> BoolArray:
        """(K,) the grip with lidar feedback reaches the can in ``rows``: the can estimated from
        the robot lidar's last (fault-free) readings, on which the policy acted, lies within
        the reach of the grip spot and within the grip tolerance of the true can."""
        out = np.zeros(self.num_envs, dtype=bool)
        est = world.estimate_cans(
            self.robot[rows], self.last_readings[rows, 0], self.grip_feedback_reach_m
        )
        seen = np.isfinite(est[:, 0])
        off = np.hypot(est[:, 0] - self.can[rows, 0], est[:, 1] - self.can[rows, 1])
        out[rows] = seen & (np.where(seen, off, np.inf) <= self.grip_tolerance_m)
        return out


def _as_actions(a: npt.NDArray[Any], k: int) -> npt.NDArray[np.int64]:
    flat = a.reshape(-1)
    if flat.shape != (k,):
        raise ValueError(f"actions: need {k} actions, got shape {a.shape}")
    ints = flat.astype(np.int64)
    if not np.array_equal(ints, flat):
        raise ValueError(f"actions: need integers 0..{world.NUM_ACTIONS - 1}, got {a}")
    return ints


def _fmt(v: FloatArray) -> str:
    return "(" + ", ".join(f"{float(x):.4f}" for x in v) + ")"
