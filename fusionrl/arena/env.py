"""The Gymnasium faces of the arena: one env on either backend, and K arenas as one VectorEnv.

Observation (both): ``scans`` float32 (3,128) metres (robot, corner 1, corner 2; beams right to
left as seen by each sensor; 0 = no echo) and ``present`` bool (3,) (sensor 0 always True). The
``present`` space is ``MultiBinary(3)``; the env returns it as numpy bool.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from fusionrl.arena import world
from fusionrl.arena.core import ArenaBatch, ArenaStep, make_backend
from fusionrl.core.config import ArenaConfig

ObsDict = dict[str, Any]  # {"scans": (3,128) float32, "present": (3,) bool}, batched in K


def observation_space() -> spaces.Dict:
    """The single-arena observation space."""
    return spaces.Dict(
        {
            "scans": spaces.Box(
                low=0.0,
                high=world.MAX_RANGE_M,
                shape=(world.NUM_SENSORS, world.NUM_BEAMS),
                dtype=np.float32,
            ),
            "present": spaces.MultiBinary(world.NUM_SENSORS),
        }
    )


class SearchPickEnv(gym.Env[ObsDict, np.int64]):
    """One search-and-pick arena (paper Sec. III, V) on the ``pybullet`` or ``vector`` backend.

    ``info``: ``distance`` (can to grip spot, m), ``success``, ``collision``, ``robot``
    (x, y, yaw), ``can`` (x, y), ``elapsed_steps``. ``reset(options={"robot": (x, y, yaw),
    "can": (x, y)})`` places both; a placement that collides or leaves the arena raises
    ValueError saying which.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        backend: str | None = None,
        config: ArenaConfig | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.config = config or ArenaConfig()
        self.backend_name = backend or self.config.backend
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: only 'rgb_array' or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.observation_space = observation_space()
        self.action_space = spaces.Discrete(world.NUM_ACTIONS)
        self._batch = ArenaBatch(make_backend(self.backend_name), 1, self.config)
        self._present = np.ones((1, world.NUM_SENSORS), dtype=bool)
        self._last = ArenaStep(
            reward=np.zeros(1, np.float32),
            terminated=np.zeros(1, bool),
            truncated=np.zeros(1, bool),
            distance=np.zeros(1),
            success=np.zeros(1, bool),
            collision=np.zeros(1, bool),
        )

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsDict, dict[str, Any]]:
        super().reset(seed=seed)
        rows = np.zeros(1, dtype=np.int64)
        self._batch.reset_rows(self.np_random, rows, options)
        distance = world.can_distances(self._batch.robot, self._batch.can)
        self._last.distance = distance
        self._last.success = np.zeros(1, bool)
        self._last.collision = np.zeros(1, bool)
        return self._observe(), self._info()

    def step(
        self, action: np.int64 | int
    ) -> tuple[ObsDict, SupportsFloat, bool, bool, dict[str, Any]]:
        self._last = self._batch.step(np.asarray([action]))
        obs = self._observe()
        r = self._last
        return obs, float(r.reward[0]), bool(r.terminated[0]), bool(r.truncated[0]), self._info()

    def _observe(self) -> ObsDict:
        scans, present = self._batch.observe(self.np_random)
        self._present = present
        return {"scans": scans[0], "present": present[0]}

    def _info(self) -> dict[str, Any]:
        b, r = self._batch, self._last
        return {
            "distance": float(r.distance[0]),
            "success": bool(r.success[0]),
            "collision": bool(r.collision[0]),
            "robot": tuple(float(v) for v in b.robot[0]),
            "can": tuple(float(v) for v in b.can[0]),
            "elapsed_steps": int(b.elapsed_steps[0]),
        }

    def render(self) -> npt.NDArray[np.uint8] | None:
        if self.render_mode != "rgb_array":
            return None
        from fusionrl.arena.render import render_frame

        b = self._batch
        return render_frame(b.robot[0], b.can[0], b.last_readings[0], self._present[0])

    def close(self) -> None:
        self._batch.backend.close()
        super().close()


class VectorArena(VectorEnv[ObsDict, npt.NDArray[np.int64], npt.NDArray[Any]]):
    """K arenas on the vector backend, stepped as one batch; autoreset mode SAME_STEP.

    When arena i ends at a step, ``obs[i]`` is already the first observation of its next episode;
    ``info["final_obs"]`` holds the last observation (rows valid where ``info["_final_obs"]``).
    ``info`` also has per-arena arrays ``distance``, ``success``, ``collision``, ``robot`` (K,3),
    ``can`` (K,2) and ``elapsed_steps`` describing the step's outcome (before any autoreset).
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": 10,
        "autoreset_mode": AutoresetMode.SAME_STEP,
    }

    def __init__(
        self,
        num_envs: int,
        config: ArenaConfig | None = None,
        seed: int | None = None,
        *,
        backend: str = "vector",
        render_mode: str | None = None,
    ) -> None:
        if backend != "vector":
            raise ValueError(
                f"backend: VectorArena runs the vector backend only, got {backend!r} "
                "(use gym.make_vec(..., vectorization_mode='sync') for pybullet)"
            )
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: only 'rgb_array' or None, got {render_mode!r}")
        self.config = config or ArenaConfig()
        self.num_envs = num_envs
        self.render_mode = render_mode
        self._batch = ArenaBatch(make_backend("vector"), num_envs, self.config)
        self.single_observation_space = observation_space()
        self.single_action_space = spaces.Discrete(world.NUM_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._rng = np.random.default_rng(seed)
        self._present = np.ones((num_envs, world.NUM_SENSORS), dtype=bool)
        self._all = np.arange(num_envs)

    def reset(
        self,
        *,
        seed: int | list[int] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[ObsDict, dict[str, Any]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._batch.reset_rows(self._rng, self._all, options)
        scans, present = self._batch.observe(self._rng)
        self._present = present
        b = self._batch
        distance = world.can_distances(b.robot, b.can)
        zeros = np.zeros(self.num_envs, dtype=bool)
        return {"scans": scans, "present": present}, self._info(distance, zeros, zeros)

    def step(
        self, actions: npt.ArrayLike
    ) -> tuple[
        ObsDict,
        npt.NDArray[np.float32],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
        dict[str, Any],
    ]:
        b = self._batch
        r = b.step(actions)
        info = self._info(r.distance, r.success, r.collision)
        scans, present = b.observe(self._rng)
        done = r.terminated | r.truncated
        if done.any():
            rows = np.flatnonzero(done)
            info["final_obs"] = {"scans": scans.copy(), "present": present.copy()}
            info["_final_obs"] = done
            b.reset_rows(self._rng, rows)
            s2, p2 = b.observe(self._rng, rows)
            scans[rows] = s2
            present[rows] = p2
        self._present = present
        return {"scans": scans, "present": present}, r.reward, r.terminated, r.truncated, info

    def _info(
        self, distance: npt.NDArray[Any], success: npt.NDArray[Any], collision: npt.NDArray[Any]
    ) -> dict[str, Any]:
        b = self._batch
        return {
            "distance": distance.copy(),
            "success": success.copy(),
            "collision": collision.copy(),
            "robot": b.robot.copy(),
            "can": b.can.copy(),
            "elapsed_steps": b.elapsed_steps.copy(),
        }

    def poses(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """The true (robot (K, 3), can (K, 2)) poses now, after any autoreset (for the scripted
        controller; a policy sees only the scans)."""
        return self._batch.robot.copy(), self._batch.can.copy()

    def render(self) -> tuple[npt.NDArray[np.uint8], ...] | None:
        """One top-down frame per arena (only with render_mode="rgb_array")."""
        if self.render_mode != "rgb_array":
            return None
        from fusionrl.arena.render import render_frame

        b = self._batch
        return tuple(
            render_frame(b.robot[i], b.can[i], b.last_readings[i], self._present[i])
            for i in range(self.num_envs)
        )

    def close_extras(self, **kwargs: Any) -> None:
        self._batch.backend.close()
