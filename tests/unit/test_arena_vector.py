"""VectorArena: a gymnasium VectorEnv of K arenas, SAME_STEP autoreset, gym.make_vec."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import fusionrl.actors  # noqa: F401  (registers fusion/SearchPick-v0)
from fusionrl.arena import SearchPickEnv, VectorArena, world
from fusionrl.core.config import ArenaConfig


def test_make_vec_gives_a_vector_arena() -> None:
    env = gym.make_vec("fusion/SearchPick-v0", num_envs=8)
    assert isinstance(env, VectorArena) and env.num_envs == 8
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    obs, info = env.reset(seed=0)
    assert obs["scans"].shape == (8, 3, 128) and obs["scans"].dtype == np.float32
    assert obs["present"].shape == (8, 3) and obs["present"].dtype == np.bool_
    assert obs in env.observation_space or env.observation_space.contains(obs)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert reward.shape == (8,) and reward.dtype == np.float32
    assert terminated.dtype == np.bool_ and truncated.dtype == np.bool_
    for key in ("distance", "success", "collision"):
        assert info[key].shape == (8,)
    assert info["robot"].shape == (8, 3) and info["can"].shape == (8, 2)
    env.close()


def _scans_at(robot: np.ndarray, can: np.ndarray) -> np.ndarray:
    """What the three lidars read at these poses (no faults): the observation they must give."""
    from fusionrl.arena.vector_backend import VectorBackend

    return world.ranges_to_readings(VectorBackend().scan(robot, can))


def test_steps_match_the_single_env() -> None:
    """K arenas placed like K single envs give the same scans, rewards and flags, step by step,
    across episode ends: ``final_obs`` is the single env's last observation and ``obs`` the
    first one of the episode that starts where the vector env reset to."""
    k = 6
    cfg = ArenaConfig(max_episode_steps=7)  # 30 steps: every arena ends at least four times
    rng = np.random.default_rng(1)
    singles = [SearchPickEnv(backend="vector", config=cfg) for _ in range(k)]
    starts = [e.reset(seed=i)[1] for i, e in enumerate(singles)]
    robot = np.array([s["robot"] for s in starts])
    can = np.array([s["can"] for s in starts])
    can[0] = world.grip_spots(robot[:1])[0]  # arena 0 grips the can at its first step
    singles[0].reset(options={"robot": robot[0], "can": can[0]})
    vec = VectorArena(k, config=cfg, seed=0)
    vec.reset(options={"robot": robot, "can": can})
    ends = {"terminated": 0, "truncated": 0}
    for step in range(30):
        actions = rng.integers(0, world.NUM_ACTIONS, k)
        if step == 0:
            actions[0] = world.GRIP
        obs, reward, terminated, truncated, info = vec.step(actions)
        robot_now, can_now = vec.poses()  # after the autoreset
        for i, e in enumerate(singles):
            o, r, te, tr, inf = e.step(int(actions[i]))
            assert reward[i] == pytest.approx(r) and terminated[i] == te and truncated[i] == tr
            assert info["collision"][i] == inf["collision"]
            np.testing.assert_allclose(info["robot"][i], inf["robot"])  # the step's outcome
            if te or tr:
                ends["terminated" if te else "truncated"] += 1
                assert info["_final_obs"][i]
                np.testing.assert_array_equal(info["final_obs"]["scans"][i], o["scans"])
                np.testing.assert_array_equal(info["final_obs"]["present"][i], o["present"])
                o, _ = e.reset(options={"robot": robot_now[i], "can": can_now[i]})
            else:
                assert "_final_obs" not in info or not info["_final_obs"][i]
            np.testing.assert_array_equal(obs["scans"][i], o["scans"])
    assert ends["terminated"] >= 1 and ends["truncated"] >= 3 * k


def test_same_step_autoreset() -> None:
    env = VectorArena(4, config=ArenaConfig(max_episode_steps=3), seed=5)
    env.reset()
    for _ in range(2):
        _, _, _, truncated, info = env.step(np.full(4, world.ROTATE_CW))
        assert not truncated.any() and "final_obs" not in info
    obs, _, terminated, truncated, info = env.step(np.full(4, world.ROTATE_CW))
    assert truncated.all() and not terminated.any()
    assert info["_final_obs"].all()
    assert info["final_obs"]["scans"].shape == (4, 3, 128)
    assert info["elapsed_steps"].tolist() == [3, 3, 3, 3]
    # final_obs is what the lidars read at the poses the episode ended in (info["robot"] and
    # info["can"] describe the step, before the reset); obs what they read at the new starts.
    np.testing.assert_array_equal(info["final_obs"]["scans"], _scans_at(info["robot"], info["can"]))
    assert info["final_obs"]["present"].all()
    robot, can = env.poses()
    assert not np.allclose(robot, info["robot"])  # the arenas did reset
    np.testing.assert_array_equal(obs["scans"], _scans_at(robot, can))
    _, _, _, _, info = env.step(np.full(4, world.GRIP))
    assert info["elapsed_steps"].tolist() == [1, 1, 1, 1]


def test_success_autoresets_only_that_arena() -> None:
    env = VectorArena(3, seed=0)
    robot = np.array([[0.0, 0.0, 0.0], [0.5, 0.3, 1.0], [-0.5, -0.2, 2.0]])
    can = world.grip_spots(robot)
    can[1] += 0.1 * np.array([np.cos(1.0), np.sin(1.0)])  # 10 cm too far for arena 1
    env.reset(options={"robot": robot, "can": can})
    _, reward, terminated, truncated, info = env.step(np.full(3, world.GRIP))
    assert terminated.tolist() == [True, False, True] and not truncated.any()
    assert info["_final_obs"].tolist() == [True, False, True]
    assert reward[1] == -1.0 and reward[0] == 0.0
    assert info["success"].tolist() == [True, False, True]


def test_seeded_vector_resets_repeat() -> None:
    a, b = VectorArena(16, seed=0), VectorArena(16, seed=1)
    oa, _ = a.reset(seed=123)
    ob, _ = b.reset(seed=123)
    np.testing.assert_array_equal(oa["scans"], ob["scans"])
    actions = np.random.default_rng(0).integers(0, 7, (20, 16))
    for act in actions:
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra[0]["scans"], rb[0]["scans"])
        np.testing.assert_array_equal(ra[1], rb[1])


def test_vector_starts_are_collision_free_and_spread() -> None:
    env = VectorArena(256, seed=3)
    _, info = env.reset()
    from fusionrl.arena.vector_backend import VectorBackend

    assert not VectorBackend().collides(info["robot"], info["can"]).any()
    assert np.ptp(info["robot"][:, 0]) > 2.0 and np.ptp(info["can"][:, 1]) > 1.5
    margin = world.CAN_SPAWN_MARGIN_M
    assert (np.abs(info["can"]) <= [world.HALF_X - margin, world.HALF_Y - margin]).all()


def test_vector_faults_and_options_validation() -> None:
    env = VectorArena(
        32, config=ArenaConfig(sensor_offline_episode_p=0.5, ray_dropout_p=0.1), seed=0
    )
    obs, _ = env.reset()
    assert obs["present"][:, 0].all() and not obs["present"][:, 1:].all()
    off = ~obs["present"]
    assert not obs["scans"][off].any()
    with pytest.raises(ValueError, match="need 32 robot poses"):
        env.reset(options={"robot": np.zeros((2, 3)), "can": np.zeros((2, 2))})
    with pytest.raises(ValueError, match="actions"):
        env.step(np.full(32, 7))
    with pytest.raises(ValueError, match="backend"):
        VectorArena(2, backend="pybullet")
