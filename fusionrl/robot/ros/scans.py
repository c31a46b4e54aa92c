"""Our scans as ``sensor_msgs/msg/LaserScan`` and back, pure (no zenoh).

**Out** (:func:`to_laserscan`): the networks' 128 beams over 180 degrees as they are
(``angle_min`` -pi/2 + pi/256, ``angle_increment`` pi/128, ``angle_max`` pi/2 - pi/256, beam 0
the rightmost), ``range_min`` 0.02 and ``range_max`` 5.6 m (the URG-04LX's), ``scan_time`` the
tick, ``time_increment`` 0 (the simulator captures a scan at one instant), the stamp the
capture time, the lidar's own frame id (:data:`FRAME_IDS`), and a beam without echo as +inf, as
REP 117 asks (our own format writes 0 there).

**In** (:func:`from_laserscan`): any publisher's LaserScan, checked and brought to what the
networks take. A scan is refused whole (:class:`fusionrl.robot.scan.ScanError`, the reason is the
counter's name) when its geometry cannot be placed (``bad_geometry``: an angle or increment
that is not finite, an increment of 0, a span beyond 360 degrees), it has no beams or an
intensities array of another length (``bad_shape``), its stamp is not a time (``bad_time``), or
its limits are not a range (``bad_range``). Beam by beam, NaN, +-inf, a reading outside the
message's own [range_min, range_max] and one outside the networks' [0.02, 5.6] m all become
0.0, the networks' "no echo" (Sec. VI: missing values are set to 0). A foreign geometry is
resampled onto the 128 bins: a bin takes the nearest echo among the beams whose bearing falls
inside it (a denser lidar), otherwise the beam whose own sector covers the bin's centre (a
sparser one), otherwise no echo (outside the lidar's field of view). The nearest echo, since an
obstacle a bin holds is the one that matters to a robot that must not hit it.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from fusionrl.core.spec import NUM_BEAMS, SENSORS
from fusionrl.robot.ros.cdr import LaserScanMsg
from fusionrl.robot.scan import (
    ANGLE_INCREMENT_RAD,
    ANGLE_MIN_RAD,
    RANGE_MAX_M,
    RANGE_MIN_M,
    ScanError,
)

__all__ = ["FRAME_IDS", "from_laserscan", "same_geometry", "to_laserscan"]

# Each lidar's frame (fusionrl/robot/ros/frames.py places them); REP 105 names the base `base_link`.
FRAME_IDS: dict[str, str] = {s: f"{s}_laser" for s in SENSORS}
_ANGLE_TOL = 1e-4
_BIN_CENTRES = ANGLE_MIN_RAD + np.arange(NUM_BEAMS) * ANGLE_INCREMENT_RAD
_FOV_START = ANGLE_MIN_RAD - ANGLE_INCREMENT_RAD / 2  # -pi/2: the right edge of bin 0


def to_laserscan(
    ranges: npt.NDArray[np.float32], *, capture_time_s: float, frame_id: str, scan_time_s: float
) -> LaserScanMsg:
    """Our 128 readings (0 = no echo) as a LaserScan (no echo = +inf)."""
    values = np.asarray(ranges, dtype=np.float32)
    if values.shape != (NUM_BEAMS,):
        raise ValueError(f"ranges of shape {values.shape}, expected ({NUM_BEAMS},)")
    sec = math.floor(capture_time_s)
    nanosec = min(round((capture_time_s - sec) * 1e9), 999_999_999)
    return LaserScanMsg(
        stamp_sec=sec,
        stamp_nanosec=nanosec,
        frame_id=frame_id,
        angle_min=ANGLE_MIN_RAD,
        angle_max=ANGLE_MIN_RAD + (NUM_BEAMS - 1) * ANGLE_INCREMENT_RAD,
        angle_increment=ANGLE_INCREMENT_RAD,
        time_increment=0.0,
        scan_time=scan_time_s,
        range_min=RANGE_MIN_M,
        range_max=RANGE_MAX_M,
        ranges=np.where(values > 0, values, np.float32(np.inf)).astype(np.float32),
    )


def same_geometry(msg: LaserScanMsg) -> bool:
    """The networks' own 128 beams (to float32 precision): no resampling needed."""
    return (
        msg.ranges.size == NUM_BEAMS
        and abs(msg.angle_min - ANGLE_MIN_RAD) < _ANGLE_TOL
        and abs(msg.angle_increment - ANGLE_INCREMENT_RAD) < _ANGLE_TOL
    )


def _check(msg: LaserScanMsg) -> None:
    n = msg.ranges.size
    if n == 0:
        raise ScanError("bad_shape", "a LaserScan without ranges")
    if msg.intensities.size not in (0, n):
        raise ScanError("bad_shape", f"{msg.intensities.size} intensities for {n} ranges")
    a0, da = msg.angle_min, msg.angle_increment
    if not (math.isfinite(a0) and math.isfinite(da)) or (n > 1 and da == 0.0):
        raise ScanError("bad_geometry", f"angle_min {a0}, angle_increment {da}")
    if abs(da) * (n - 1) > 2 * math.pi + _ANGLE_TOL:
        raise ScanError("bad_geometry", f"{n} beams of {da} rad span more than 360 degrees")
    if msg.stamp_sec < 0 or not 0 <= msg.stamp_nanosec < 1_000_000_000:
        raise ScanError("bad_time", f"stamp {msg.stamp_sec} s {msg.stamp_nanosec} ns")
    lo, hi = msg.range_min, msg.range_max
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo < 0 or hi <= lo:
        raise ScanError("bad_range", f"range_min {lo}, range_max {hi}")


def _clean(msg: LaserScanMsg) -> npt.NDArray[np.float32]:
    """Each beam's reading or 0 (no echo): NaN, inf and anything out of range."""
    r = msg.ranges.astype(np.float64)
    lo = max(msg.range_min, RANGE_MIN_M)
    hi = min(msg.range_max, RANGE_MAX_M)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(r) & (r >= lo) & (r <= hi)
    return np.where(ok, r, 0.0).astype(np.float32)


def from_laserscan(msg: LaserScanMsg) -> npt.NDArray[np.float32]:
    """The 128 readings the networks take (0 = no echo); :class:`ScanError` if unusable."""
    _check(msg)
    r = _clean(msg)
    if same_geometry(msg):
        return r
    n = r.size
    angles = msg.angle_min + np.arange(n) * msg.angle_increment
    # a denser lidar: the nearest echo among the beams inside each bin
    bins = np.floor((angles - _FOV_START) / ANGLE_INCREMENT_RAD).astype(np.int64)
    inside = (bins >= 0) & (bins < NUM_BEAMS)
    nearest = np.full(NUM_BEAMS, np.inf)
    echo = inside & (r > 0)
    np.minimum.at(nearest, bins[echo], r[echo].astype(np.float64))
    hit = np.zeros(NUM_BEAMS, dtype=bool)
    hit[bins[inside]] = True
    out = np.where(np.isfinite(nearest), nearest, 0.0)
    # a sparser one: the beam whose own sector (half an increment each side) covers the centre
    step = msg.angle_increment if n > 1 else ANGLE_INCREMENT_RAD
    idx = np.rint((_BIN_CENTRES - msg.angle_min) / step).astype(np.int64)
    valid = (idx >= 0) & (idx < n)
    idx_c = np.clip(idx, 0, n - 1)
    covers = valid & (np.abs(angles[idx_c] - _BIN_CENTRES) <= abs(step) / 2 + 1e-9)
    fill = ~hit & covers
    out[fill] = r[idx_c[fill]]
    return out.astype(np.float32)
