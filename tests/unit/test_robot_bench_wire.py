"""``fusion bench wire`` (fusionrl.robot.bench.bench_wire): it counts the bytes each wire puts on
the link and checks every scan's round trip; its times are printed, never asserted."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from fusionrl.robot.bench import bench_wire


def test_the_bytes_per_scan_are_each_wires_message() -> None:
    figures = bench_wire(calls=20)
    wires = figures["wires"]
    assert wires["fusion"]["bytes"] == 50 + 4 * 128  # header, 128 float32
    # CDR of a corner's LaserScan (580, docs/robot.md) plus the 33-byte attachment
    assert wires["ros2"]["bytes"] == 580 + 33
    for f in wires.values():
        assert 0 < f["encode_p50_s"] <= f["encode_p99_s"]
        assert 0 < f["decode_p50_s"] <= f["decode_p99_s"]


def test_the_command_prints_json() -> None:
    from fusionrl.app.cli import app

    done = CliRunner().invoke(app, ["bench", "wire", "--calls", "10", "--json"])
    assert done.exit_code == 0, done.output
    assert set(json.loads(done.output)["wires"]) == {"fusion", "ros2"}
