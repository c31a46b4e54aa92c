"""The two backends answer the world's two questions alike, over many random states.

At a silhouette (a beam grazing the can or a corner of the base) two exact ray casters can
disagree by a whole wall distance: pybullet's cylinder is about 0.5 mm fatter for grazing rays.
So a beam agrees when pybullet's reading lies within 3 mm of the vector backend's reading for the
scene as it is, or grown or shrunk by 1 mm; and a collision verdict may differ only where the
base is within 1 mm of contact. Both must be rare, and they are counted.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from fusionrl.arena import world
from fusionrl.arena.core import ArenaBatch
from fusionrl.arena.pybullet_backend import PybulletBackend
from fusionrl.arena.vector_backend import VectorBackend
from fusionrl.core.config import ArenaConfig

MM = 1e-3


@pytest.fixture(scope="module")
def pybullet_backend() -> Iterator[PybulletBackend]:
    b = PybulletBackend()
    yield b
    b.close()


def random_states(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    robot, can = world.sample_uniform_states(rng, 4 * n)
    ok = ~VectorBackend().collides(robot, can)
    return robot[ok][:n], can[ok][:n]


def assert_scans_agree(robot: np.ndarray, can: np.ndarray, pybullet: np.ndarray) -> None:
    nominal = world.ranges_to_readings(VectorBackend().scan(robot, can))
    grown = world.ranges_to_readings(VectorBackend(inflate_m=MM).scan(robot, can))
    shrunk = world.ranges_to_readings(VectorBackend(inflate_m=-MM).scan(robot, can))
    lo = np.minimum(np.minimum(nominal, grown), shrunk) - 3 * MM
    hi = np.maximum(np.maximum(nominal, grown), shrunk) + 3 * MM
    outside = (pybullet < lo) | (pybullet > hi)
    assert not outside.any(), (
        f"{outside.sum()} beams disagree, e.g. state/sensor/beam {np.argwhere(outside)[:5]}"
    )
    close = np.abs(pybullet - nominal) <= 3 * MM
    assert close.mean() > 0.998, f"only {close.mean():.4%} of beams within 3 mm"


def test_scans_agree_on_random_states(pybullet_backend: PybulletBackend) -> None:
    robot, can = random_states(250, seed=11)
    pb = world.ranges_to_readings(pybullet_backend.scan(robot, can))
    assert_scans_agree(robot, can, pb)


def test_collisions_agree_on_random_states(pybullet_backend: PybulletBackend) -> None:
    rng = np.random.default_rng(12)
    robot, can = world.sample_uniform_states(rng, 600)
    got_v = VectorBackend().collides(robot, can)
    got_p = pybullet_backend.collides(robot, can)
    near = VectorBackend(inflate_m=MM).collides(robot, can) != VectorBackend(
        inflate_m=-MM
    ).collides(robot, can)
    assert 0.1 < got_v.mean() < 0.6  # both verdicts are well represented
    differ = (got_v != got_p) & ~near
    assert not differ.any(), f"collision verdicts differ at {np.flatnonzero(differ)}"


def test_collisions_agree_near_contact(pybullet_backend: PybulletBackend) -> None:
    """States straddling contact: base within 2 cm of a wall, the can or a housing."""
    robot, can = random_states(200, seed=13)
    rng = np.random.default_rng(14)
    # Push every base a random 0-4 cm along a random direction: many cross into contact.
    d = rng.normal(size=(200, 2))
    d *= rng.uniform(0, 0.04, (200, 1)) / np.linalg.norm(d, axis=1, keepdims=True)
    robot = robot.copy()
    robot[:, :2] += d
    got_v = VectorBackend().collides(robot, can)
    got_p = pybullet_backend.collides(robot, can)
    near = VectorBackend(inflate_m=MM).collides(robot, can) != VectorBackend(
        inflate_m=-MM
    ).collides(robot, can)
    assert not ((got_v != got_p) & ~near).any()


def test_episodes_agree_step_by_step(pybullet_backend: PybulletBackend) -> None:
    """The same actions from the same states: same collisions, rewards, flags and scans."""
    k, steps = 60, 6
    robot, can = random_states(k, seed=15)
    cfg = ArenaConfig()
    vec, pyb = ArenaBatch(VectorBackend(), k, cfg), ArenaBatch(pybullet_backend, k, cfg)
    rng = np.random.default_rng(16)
    rows = np.arange(k)
    for b in (vec, pyb):
        b.reset_rows(rng, rows, {"robot": robot, "can": can})
    collisions = 0
    for _ in range(steps):
        actions = rng.integers(0, world.NUM_ACTIONS, k)
        rv, rp = vec.step(actions), pyb.step(actions)
        near = rv.collision != rp.collision
        if near.any():  # only where a candidate pose lies within 1 mm of contact
            cand = world.apply_actions(pyb.robot[near], actions[near])
            grown = VectorBackend(inflate_m=MM).collides(cand, pyb.can[near])
            shrunk = VectorBackend(inflate_m=-MM).collides(cand, pyb.can[near])
            assert (grown != shrunk).all()
            pyb.robot[near] = vec.robot[near]
        collisions += int(rv.collision.sum())
        np.testing.assert_array_equal(rv.terminated, rp.terminated)
        np.testing.assert_array_equal(rv.truncated, rp.truncated)
        ok = ~near
        np.testing.assert_allclose(rv.reward[ok], rp.reward[ok], atol=1e-6)
        np.testing.assert_allclose(vec.robot, pyb.robot, atol=1e-12)
        sp, _ = pyb.observe(rng)
        assert_scans_agree(vec.robot, vec.can, sp)
    assert collisions > 0
