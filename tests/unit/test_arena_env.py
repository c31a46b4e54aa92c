"""SearchPickEnv on both backends: geometry of the scans, the rules, resets, registration."""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import fusionrl.actors  # noqa: F401  (registers fusion/SearchPick-v0)
from fusionrl.arena import SearchPickEnv, world
from fusionrl.core.config import ArenaConfig

BACKENDS = ("vector", "pybullet")
L = world.ROBOT_LIDAR_OFFSET_M
R = world.CAN_RADIUS_M


@pytest.fixture(params=BACKENDS)
def env(request: pytest.FixtureRequest) -> Iterator[SearchPickEnv]:
    e = SearchPickEnv(backend=request.param)
    yield e
    e.close()


def place(env: SearchPickEnv, robot: tuple[float, ...], can: tuple[float, float]) -> dict:
    obs, _ = env.reset(seed=0, options={"robot": robot, "can": can})
    return obs


@pytest.mark.parametrize("backend", BACKENDS)
def test_check_env_passes(backend: str) -> None:
    e = gym.make("fusion/SearchPick-v0", backend=backend, render_mode="rgb_array").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(e, skip_render_check=False)
    e.close()


def test_observation_layout(env: SearchPickEnv) -> None:
    obs, info = env.reset(seed=3)
    assert obs["scans"].shape == (3, 128) and obs["scans"].dtype == np.float32
    assert obs["present"].dtype == np.bool_ and obs["present"].tolist() == [True, True, True]
    assert set(info) >= {"distance", "success", "collision", "robot", "can"}
    assert len(info["robot"]) == 3 and len(info["can"]) == 2


@pytest.mark.parametrize("pose", [(-0.6, 0.1, 0.0), (0.3, -0.2, 2.3), (-0.2, 0.25, -1.1)])
def test_can_straight_ahead_read_by_centre_beams(env: SearchPickEnv, pose: tuple) -> None:
    x, y, yaw = pose
    u = np.array([math.cos(yaw), math.sin(yaw)])
    readings = []
    for gap in (0.4, 0.7):  # lidar to the can's surface, then 0.3 m further
        can = np.array([x, y]) + (L + gap + R) * u
        obs = place(env, pose, (float(can[0]), float(can[1])))
        centre = obs["scans"][0, 63:65]
        # The two centre beams are 0.7 degrees off the axis: the exact surface distance along
        # them exceeds the gap by r - sqrt(r^2 - (gap tan 0.7 deg)^2) < 1.3 mm.
        np.testing.assert_allclose(centre, gap, atol=3e-3)
        readings.append(centre.mean())
    assert readings[1] - readings[0] == pytest.approx(0.3, abs=3e-3)


def test_beams_run_right_to_left(env: SearchPickEnv) -> None:
    # Robot facing +x; the can to its front right (negative y) is seen by low-index beams.
    obs = place(env, (-0.5, 0.2, 0.0), (0.0, -0.1))
    can_beams = np.flatnonzero(obs["scans"][0] < 0.7)
    assert can_beams.size and can_beams.max() < 64
    obs = place(env, (-0.5, -0.2, 0.0), (0.0, 0.1))
    can_beams = np.flatnonzero(obs["scans"][0] < 0.7)
    assert can_beams.size and can_beams.min() >= 64


def expected_corner_walls(sensor: int) -> np.ndarray:
    """Distances the 2.7 x 1.8 m rectangle implies, beam by beam (independent of the backends)."""
    x0, y0, th = world.CORNER_SENSOR_POSES[sensor - 1]
    out = np.empty(world.NUM_BEAMS)
    for i, a in enumerate(th + world.BEAM_ANGLES_RAD):
        dx, dy = math.cos(a), math.sin(a)
        ts = []
        if dx > 1e-12:
            ts.append((world.HALF_X - x0) / dx)
        if dx < -1e-12:
            ts.append((-world.HALF_X - x0) / dx)
        if dy > 1e-12:
            ts.append((world.HALF_Y - y0) / dy)
        if dy < -1e-12:
            ts.append((-world.HALF_Y - y0) / dy)
        out[i] = min(ts)
    return out


def test_corner_lidars_read_the_rectangle(env: SearchPickEnv) -> None:
    # Robot and can parked near the (+x,-y) corner, out of the way of most beams.
    obs = place(env, (1.0, -0.6, 0.0), (0.5, -0.8))
    for sensor in (1, 2):
        want = expected_corner_walls(sensor)
        got = obs["scans"][sensor]
        # Beams that see the robot, the can or the other housing read nearer than the walls.
        assert np.all(got <= want + 3e-3)
        wall_beams = np.abs(got - want) < 3e-3
        assert wall_beams.sum() >= 100
        # The 64 beams within 45 degrees of the bisector look into the arena; the others see the
        # sensor's own two walls, 5 cm away across the corner.
        side = np.abs(world.BEAM_ANGLES_RAD) > math.pi / 4 + 0.02
        np.testing.assert_allclose(got[side], want[side], atol=3e-3)
        # The edge beams, 0.7 degrees short of the walls, cross the corner 7.2 cm from the sensor;
        # along the bisector the far corner is (1.8 - 2 * 0.05) / sin 45 deg away.
        edge = world.CORNER_INSET_M / math.sin(math.pi / 4 - math.pi / 256)
        np.testing.assert_allclose(got[[0, 127]], edge, atol=3e-3)
        far = (world.ARENA_WIDTH_M - world.CORNER_INSET_M) / math.sin(math.pi / 4 - math.pi / 256)
        assert want[63] == pytest.approx(far, abs=1e-9)


def test_collision_with_a_wall_is_not_carried_out(env: SearchPickEnv) -> None:
    front_gap = 0.03  # less than one 6 cm step
    pose = (world.HALF_X - world.ROBOT_HALF_LENGTH - front_gap, 0.0, 0.0)
    place(env, pose, (-1.0, 0.0))
    _, reward, terminated, truncated, info = env.step(world.FORWARD)
    assert info["collision"] and reward == -1.0 and not terminated and not truncated
    np.testing.assert_allclose(info["robot"], pose)
    _, reward, _, _, info = env.step(world.BACKWARD)  # away from the wall is fine
    assert not info["collision"] and reward > -1.0
    # Rotating a base that is pressed sideways against a wall sweeps a corner into it.
    place(env, (0.0, world.HALF_Y - world.ROBOT_HALF_WIDTH - 0.005, 0.0), (-1.0, -0.5))
    _, reward, _, _, info = env.step(world.ROTATE_CCW)
    assert info["collision"] and reward == -1.0


def test_collision_with_the_can(env: SearchPickEnv) -> None:
    # The can's surface 4 cm ahead of the front face: one step forward would overlap it.
    pose = (0.0, 0.0, 0.5)
    u = np.array([math.cos(0.5), math.sin(0.5)])
    can = (world.ROBOT_HALF_LENGTH + 0.04 + R) * u
    place(env, pose, (float(can[0]), float(can[1])))
    _, reward, _, _, info = env.step(world.FORWARD)
    assert info["collision"] and reward == -1.0
    np.testing.assert_allclose(info["robot"], pose, atol=1e-12)


def test_grip_success_terminates_with_reward_near_zero(env: SearchPickEnv) -> None:
    pose = (0.2, -0.1, -2.0)
    spot = world.grip_spots(np.array([pose]))[0]
    place(env, pose, (float(spot[0]), float(spot[1])))
    _, reward, terminated, truncated, info = env.step(world.GRIP)
    assert terminated and not truncated and info["success"]
    assert reward == 0.0 and info["distance"] == pytest.approx(0.0, abs=1e-12)
    # Within the tolerance but off the spot: success, reward -distance / max distance.
    off = spot + 0.045 * np.array([-math.sin(pose[2]), math.cos(pose[2])])
    place(env, pose, (float(off[0]), float(off[1])))
    _, reward, terminated, _, info = env.step(world.GRIP)
    assert terminated and info["success"]
    assert reward == pytest.approx(-0.045 / world.MAX_DISTANCE_M, abs=1e-6)


def test_grip_elsewhere_gives_minus_one_and_goes_on(env: SearchPickEnv) -> None:
    pose = (0.0, 0.0, 0.0)
    place(env, pose, (world.GRIP_OFFSET_M + 0.07, 0.0))
    _, reward, terminated, truncated, info = env.step(world.GRIP)
    assert reward == -1.0 and not terminated and not truncated and not info["success"]
    assert not info["collision"]
    _, reward, terminated, _, info = env.step(world.FORWARD)  # the episode goes on
    assert not terminated and reward == pytest.approx(-0.01 / world.MAX_DISTANCE_M, abs=1e-6)


def test_without_the_grip_penalty_a_failed_grip_is_a_step_that_changes_nothing() -> None:
    from fusionrl.core.config import ArenaConfig

    free = SearchPickEnv(backend="vector", config=ArenaConfig(failed_grip_penalty=False))
    pose = (0.0, 0.0, 0.0)
    place(free, pose, (world.GRIP_OFFSET_M + 0.07, 0.0))
    _, reward, terminated, _, info = free.step(world.GRIP)
    assert not terminated and not info["success"] and not info["collision"]
    assert reward == pytest.approx(-0.07 / world.MAX_DISTANCE_M, abs=1e-6)
    np.testing.assert_allclose(info["robot"], pose, atol=1e-12)
    free.close()


def test_reward_minus_one_at_the_extreme(env: SearchPickEnv) -> None:
    x = -world.HALF_X + world.ROBOT_HALF_LENGTH + world.TRANSLATION_STEP_M
    y = world.HALF_Y - world.ROBOT_HALF_WIDTH
    can = (world.HALF_X - R, -world.HALF_Y + R)
    _, info = env.reset(options={"robot": (x, y, math.pi), "can": can})
    _, reward, _, _, info = env.step(world.FORWARD)  # into the corner: the farthest state
    assert not info["collision"]
    assert info["distance"] == pytest.approx(world.MAX_DISTANCE_M, abs=1e-9)
    assert reward == pytest.approx(-1.0, abs=1e-6)


def test_truncation_at_100_steps(env: SearchPickEnv) -> None:
    env.reset(seed=1)
    for i in range(1, 101):
        _, _, terminated, truncated, info = env.step(world.ROTATE_CW if i % 2 else world.ROTATE_CCW)
        assert not terminated
        assert truncated == (i == 100), i
    assert info["elapsed_steps"] == 100


def test_seeded_resets_repeat_exactly(env: SearchPickEnv) -> None:
    a, ia = env.reset(seed=42)
    steps_a = [env.step(k % 7) for k in range(5)]
    b, ib = env.reset(seed=42)
    steps_b = [env.step(k % 7) for k in range(5)]
    np.testing.assert_array_equal(a["scans"], b["scans"])
    assert ia == ib
    for sa, sb in zip(steps_a, steps_b, strict=True):
        np.testing.assert_array_equal(sa[0]["scans"], sb[0]["scans"])
        assert sa[1:] == sb[1:]
    c, ic = env.reset(seed=43)
    assert ic["robot"] != ia["robot"]


def test_same_seed_same_start_on_both_backends() -> None:
    infos = []
    for backend in BACKENDS:
        e = SearchPickEnv(backend=backend)
        infos.append([e.reset(seed=s)[1] for s in range(5)])
        e.close()
    for a, b in zip(*infos, strict=True):
        assert a["robot"] == b["robot"] and a["can"] == b["can"]


@pytest.mark.parametrize(
    ("robot", "can", "why"),
    [
        ((1.3, 0.0, 0.0), (0.0, 0.0), "the base leaves the arena"),
        ((0.0, 0.0, 0.0), (1.34, 0.0), "the can leaves the arena"),
        ((0.0, 0.0, 0.0), (0.3, 0.0), "the base overlaps the can"),
        ((-1.05, -0.7, 0.0), (0.5, 0.5), "the base overlaps corner sensor 1"),
        ((0.0, 0.0, 0.0), (1.29, 0.85), "the can overlaps corner sensor 2"),
    ],
)
def test_bad_placements_are_named(env: SearchPickEnv, robot: tuple, can: tuple, why: str) -> None:
    with pytest.raises(ValueError, match=why):
        env.reset(options={"robot": robot, "can": can})


def test_faults_take_remote_sensors_offline() -> None:
    cfg = ArenaConfig(sensor_offline_episode_p=1.0)
    e = SearchPickEnv(backend="vector", config=cfg)
    obs, _ = e.reset(seed=0)
    assert obs["present"].tolist() == [True, False, False]
    assert not obs["scans"][1:].any() and obs["scans"][0].any()
    e.close()
    e = SearchPickEnv(backend="vector", config=ArenaConfig(ray_dropout_p=1.0))
    obs, _ = e.reset(seed=0)
    assert not obs["scans"].any() and obs["present"].all()
    e.close()


def test_per_step_faults_and_no_fault_stream() -> None:
    e = SearchPickEnv(backend="vector", config=ArenaConfig(sensor_offline_step_p=0.5))
    e.reset(seed=0)
    present = np.array([e.step(world.GRIP)[0]["present"] for _ in range(200)])
    assert present[:, 0].all()
    assert 0.35 < present[:, 1:].mean() < 0.65
    e.close()
    # Fault probabilities of 0 draw nothing: the seeded episode is the default one.
    a = SearchPickEnv(backend="vector", config=ArenaConfig())
    b = SearchPickEnv(backend="vector", config=ArenaConfig(ray_dropout_p=0.0))
    assert a.reset(seed=9)[1] == b.reset(seed=9)[1]


def test_gym_make_both_backends() -> None:
    for backend in BACKENDS:
        e = gym.make("fusion/SearchPick-v0", backend=backend)
        obs, _ = e.reset(seed=0)
        assert e.unwrapped.backend_name == backend
        obs, reward, *_ = e.step(e.action_space.sample())
        assert obs["scans"].shape == (3, 128)
        e.close()


def test_render_rgb_array() -> None:
    e = SearchPickEnv(backend="vector", render_mode="rgb_array")
    e.reset(seed=0)
    frame = e.render()
    assert frame is not None and frame.dtype == np.uint8 and frame.ndim == 3
    assert frame.shape[2] == 3 and frame.shape[1] > frame.shape[0]
    e.close()


def test_importing_the_arena_pulls_neither_zenoh_nor_pybullet() -> None:
    """docs/architecture.md, "Layers": the arena does not import zenoh; pybullet loads only with
    its backend."""
    import subprocess
    import sys

    code = (
        "import sys, fusionrl.arena, gymnasium as gym; "
        "gym.make('fusion/SearchPick-v0', backend='vector');"
        "print(sorted(m for m in ('zenoh', 'pybullet', 'torch') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_gymnasium_makes_the_env_by_module_and_id_in_a_fresh_interpreter() -> None:
    """Gymnasium's own way to reach a third-party env (``"module:id"``: it imports the module,
    which registers the id); gymnasium 1.x reads no package entry points."""
    import subprocess
    import sys

    code = (
        "import gymnasium as gym, sys; "
        "env = gym.make('fusionrl.arena:fusion/SearchPick-v0', backend='vector'); "
        "obs, _ = env.reset(seed=0); print(sorted(obs), 'fusionrl.arena' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["['present',", "'scans']", "True"]
