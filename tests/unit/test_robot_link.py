"""The corner lidars' link model (fusionrl.robot.link) and its options (fusionrl.robot.config):
seeded, so every figure below is exact for its seed; the tolerances are a few standard errors."""

from __future__ import annotations

import numpy as np
import pytest

from fusionrl.core.config import ConfigError
from fusionrl.robot.config import LinkConfig, RobotConfig, build_config, parse_links
from fusionrl.robot.link import DelayLine, Link


def _losses(cfg: LinkConfig, n: int, seed: int = 0, period_s: float = 0.1) -> np.ndarray:
    link = Link(cfg, np.random.default_rng(seed))
    return np.array([link.send(i * period_s) is None for i in range(n)])


def _runs(lost: np.ndarray) -> np.ndarray:
    """Lengths of the runs of consecutive losses."""
    padded = np.concatenate([[False], lost, [False]]).astype(int)
    edges = np.diff(padded)
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


def test_a_perfect_link_delivers_everything_at_once_and_draws_nothing() -> None:
    rng = np.random.default_rng(5)
    before = rng.bit_generator.state
    link = Link(LinkConfig(), rng)
    assert [link.send(t) for t in (0.0, 0.1, 0.2)] == [0.0, 0.1, 0.2]
    assert rng.bit_generator.state == before
    assert link.counts == {"sent": 3, "delivered": 3, "lost": 0, "burst": 0, "outage": 0}


def test_independent_loss_has_its_rate_and_repeats_with_its_seed() -> None:
    cfg = LinkConfig(loss=0.3)
    lost = _losses(cfg, 20_000)
    assert abs(lost.mean() - 0.3) < 0.015
    assert np.array_equal(lost, _losses(cfg, 20_000))  # same seed, same losses
    assert not np.array_equal(lost, _losses(cfg, 20_000, seed=1))
    # independent: runs of losses are short (mean 1 / (1 - 0.3) = 1.43)
    assert _runs(lost).mean() < 1.6


def test_gilbert_elliott_loses_in_bursts_at_the_stationary_rate() -> None:
    cfg = LinkConfig(burst_enter_p=0.1, burst_exit_p=0.2)  # bad 1/3 of scans, loses them all
    assert Link.expected_loss(cfg) == pytest.approx(1 / 3)
    lost = _losses(cfg, 40_000)
    assert abs(lost.mean() - 1 / 3) < 0.03
    runs = _runs(lost)
    assert 4.0 < runs.mean() < 6.0  # a burst lasts 1 / exit_p = 5 scans on average
    iid = _losses(LinkConfig(loss=1 / 3), 40_000)
    assert _runs(iid).mean() < 2.0  # the same rate, independent: much shorter runs


def test_bursts_with_a_lossy_good_state() -> None:
    cfg = LinkConfig(loss=0.1, burst_enter_p=0.05, burst_exit_p=0.45, burst_loss=0.5)
    expected = 0.9 * 0.1 + 0.1 * 0.5
    assert Link.expected_loss(cfg) == pytest.approx(expected)
    assert abs(_losses(cfg, 40_000).mean() - expected) < 0.015


def test_outages_last_their_length_and_take_their_share_of_time() -> None:
    cfg = LinkConfig(outage_every_s=7.0, outage_s=3.0)
    link = Link(cfg, np.random.default_rng(3))
    lost = np.array([link.send(i * 0.1) is None for i in range(30_000)])  # 3000 s at 10 Hz
    assert link.counts["outage"] == lost.sum() and link.counts["lost"] == 0
    assert abs(lost.mean() - Link.expected_outage_share(cfg)) < 0.04
    runs = _runs(lost)[:-1]  # the last one may be cut by the end of the run
    assert np.median(runs) == 30  # 3 s at 10 Hz
    # two outages may touch (a gap under one scan) and lose 60 in a row; none is shorter
    assert set(np.unique(runs % 30)) <= {0, 1, 29} and runs.min() >= 29


def test_delay_and_jitter() -> None:
    cfg = LinkConfig(delay_s=0.03, jitter_s=0.02)
    link = Link(cfg, np.random.default_rng(0))
    delays = np.array([link.send(i * 0.1) - i * 0.1 for i in range(20_000)])
    assert delays.min() >= 0.03
    assert abs(delays.mean() - 0.05) < 0.002
    late = np.mean(delays > 0.05)  # later than the policy's 50 ms window: exp(-1)
    assert abs(late - np.exp(-1)) < 0.02


def test_time_must_not_go_backwards() -> None:
    link = Link(LinkConfig(loss=0.1), np.random.default_rng(0))
    link.send(1.0)
    with pytest.raises(ValueError, match="backwards"):
        link.send(0.5)


def test_the_delay_line_hands_back_in_arrival_order() -> None:
    line = DelayLine()
    for arrival, item in ((0.3, "c"), (0.1, "a"), (0.2, "b"), (0.2, "b2")):
        line.put(arrival, item)
    assert line.next_s() == 0.1
    assert line.due(0.05) == []
    assert line.due(0.2) == ["a", "b", "b2"]
    assert len(line) == 1 and line.due(1.0) == ["c"] and line.next_s() is None


def test_link_options_parse_per_corner_and_for_both() -> None:
    links = parse_links({"loss": ["corner1=0.3"], "outage": ["corners=7:3"], "burst": []})
    assert links["corner1"] == {"loss": 0.3, "outage_every_s": 7.0, "outage_s": 3.0}
    assert links["corner2"] == {"outage_every_s": 7.0, "outage_s": 3.0}
    cfg = build_config({"lockstep": True}, links)
    assert cfg.links["corner1"].loss == 0.3 and cfg.links["corner2"].loss == 0.0
    assert RobotConfig().links["corner1"].perfect


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"loss": ["robot=0.1"]}, "wired"),
        ({"loss": ["corner3=0.1"]}, "corner1, corner2 or corners"),
        ({"loss": ["corner1"]}, "SENSOR=VALUE"),
        ({"loss": ["corner1=lots"]}, "not a number"),
        ({"burst": ["corner1=0.1"]}, "corner1=BURST_ENTER_P:BURST_EXIT_P"),
    ],
)
def test_bad_link_options_name_the_option(options: dict[str, list[str]], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_links(options)


@pytest.mark.parametrize(
    ("values", "links", "field"),
    [
        ({}, {"corner1": {"loss": 1.5}, "corner2": {}}, "robot.links.corner1.loss"),
        ({}, {"corner1": {"outage_s": 3.0}, "corner2": {}}, "robot.links.corner1"),
        ({"wait_s": 0.2}, None, "wait_s (0.2) must be shorter than tick_s"),
        ({"max_age_s": 0}, None, "robot.max_age_s"),
    ],
)
def test_bad_values_fail_naming_the_field(values, links, field) -> None:
    with pytest.raises(ConfigError, match=field.replace("(", r"\(").replace(")", r"\)")):
        build_config(values, links)
