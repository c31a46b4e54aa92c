"""The lidars' frames (fusionrl.robot.ros.frames) against the arena's geometry and docs/robot.md,
and the policy node's stamp check (fusionrl.robot.stamps): pure."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fusionrl.arena import world
from fusionrl.robot.ros.frames import launch_lines, static_transforms
from fusionrl.robot.stamps import StampCheck

DOCS = Path(__file__).resolve().parents[2] / "docs" / "robot.md"


def test_frames_place_each_lidar_where_the_arena_casts_its_beams() -> None:
    robot = np.array([[0.4, -0.3, 1.1]])
    poses = world.sensor_poses(robot)[0]
    by_child = {t.child: t for t in static_transforms()}
    assert set(by_child) == {"robot_laser", "corner1_laser", "corner2_laser"}
    # the robot's lidar: base_link at the robot's pose, then the static offset
    t = by_child["robot_laser"]
    c, s = math.cos(1.1), math.sin(1.1)
    got = (0.4 + c * t.x_m - s * t.y_m, -0.3 + s * t.x_m + c * t.y_m, 1.1 + t.yaw_rad)
    np.testing.assert_allclose(got, poses[0], atol=1e-12)
    for i, name in ((1, "corner1_laser"), (2, "corner2_laser")):
        t = by_child[name]
        assert t.parent == "arena"
        np.testing.assert_allclose((t.x_m, t.y_m, t.yaw_rad), poses[i], atol=1e-12)
    assert all(t.z_m == world.SCAN_HEIGHT_M for t in by_child.values())


def test_docs_list_the_launch_lines() -> None:
    text = DOCS.read_text()
    for line in launch_lines():
        assert line in text, line


def test_stamp_check_counts_future_and_stale_scans_and_reports_the_lags() -> None:
    check = StampCheck(max_age_s=0.1)
    assert check.observe(0, stamp_s=10.0, arrival_s=10.004) is None
    assert check.observe(0, stamp_s=10.1, arrival_s=10.101) is None
    assert check.observe(1, stamp_s=10.2, arrival_s=10.19) == "future"  # 10 ms ahead
    assert check.observe(1, stamp_s=10.0, arrival_s=10.3) == "stale"
    assert check.observe(1, stamp_s=10.3, arrival_s=10.299) is None  # within the tolerance
    rec = check.record()
    assert rec["policy/stamp_lag_s_min[robot]"] == pytest.approx(0.001)
    assert rec["policy/stamp_lag_s_p50[robot]"] == pytest.approx(0.0025)
    assert rec["policy/future_stamps[corner1]"] == 1 and rec["policy/stale_stamps[corner1]"] == 1
    assert rec["policy/stamp_lag_s_min[corner2]"] is None
    # a new period: the lags start again, the counts go on
    again = check.record()
    assert again["policy/stamp_lag_s_p50[robot]"] is None
    assert again["policy/future_stamps[corner1]"] == 1
