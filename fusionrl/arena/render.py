"""A top-down picture of one arena (PIL): walls, housings, robot, can, grip spot and the rays.

World +y points up in the picture. Rays are drawn from each present sensor to where its beams
read an echo (a 0 reading draws nothing): red for the robot's lidar, blue and green for the
corner lidars.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fusionrl.arena import world

PX_PER_M = 200
MARGIN_PX = 24
WIDTH_PX = int(world.ARENA_LENGTH_M * PX_PER_M) + 2 * MARGIN_PX
HEIGHT_PX = int(world.ARENA_WIDTH_M * PX_PER_M) + 2 * MARGIN_PX
_RAY_COLOURS = ((220, 40, 40, 90), (40, 90, 220, 90), (30, 160, 60, 90))


def _px(x: float, y: float) -> tuple[float, float]:
    return (MARGIN_PX + (x + world.HALF_X) * PX_PER_M, MARGIN_PX + (world.HALF_Y - y) * PX_PER_M)


def render_frame(
    robot: npt.NDArray[np.float64],
    can: npt.NDArray[np.float64],
    readings: npt.NDArray[np.float32] | None = None,
    present: npt.NDArray[np.bool_] | None = None,
) -> npt.NDArray[np.uint8]:
    """(H, W, 3) uint8 picture of one state; ``readings`` (3,128) metres draw the rays."""
    from PIL import Image, ImageDraw

    img = Image.new("RGBA", (WIDTH_PX, HEIGHT_PX), (250, 250, 250, 255))
    draw = ImageDraw.Draw(img)
    draw.rectangle(
        [_px(-world.HALF_X, world.HALF_Y), _px(world.HALF_X, -world.HALF_Y)],
        fill=(235, 235, 228, 255),
        outline=(60, 60, 60, 255),
        width=4,
    )
    rays = Image.new("RGBA", img.size, (0, 0, 0, 0))
    rdraw = ImageDraw.Draw(rays)
    poses = world.sensor_poses(robot.reshape(1, 3))[0]
    if readings is not None:
        shown = np.ones(world.NUM_SENSORS, bool) if present is None else np.asarray(present, bool)
        for s in range(world.NUM_SENSORS):
            if not shown[s]:
                continue
            ox, oy, th = poses[s]
            ang = th + world.BEAM_ANGLES_RAD
            for d, a in zip(readings[s], ang, strict=True):
                if d > 0:
                    end = _px(ox + d * np.cos(a), oy + d * np.sin(a))
                    rdraw.line([_px(ox, oy), end], fill=_RAY_COLOURS[s], width=1)
    img = Image.alpha_composite(img, rays)
    draw = ImageDraw.Draw(img)
    for hx, hy in world.HOUSING_CENTRES:
        _circle(draw, hx, hy, world.HOUSING_RADIUS_M, (90, 90, 90, 255))
    corners = world.robot_corners(robot.reshape(1, 3))[0]
    draw.polygon(
        [_px(x, y) for x, y in corners], fill=(250, 200, 60, 255), outline=(90, 70, 0, 255)
    )
    front = (corners[0] + corners[1]) / 2
    draw.line([_px(robot[0], robot[1]), _px(*front)], fill=(90, 70, 0, 255), width=2)
    _circle(draw, poses[0, 0], poses[0, 1], 0.02, (220, 40, 40, 255))
    _circle(draw, float(can[0]), float(can[1]), world.CAN_RADIUS_M, (200, 30, 30, 255))
    gx, gy = world.grip_spots(robot.reshape(1, 3))[0]
    a, b = _px(gx, gy)
    draw.line([(a - 6, b - 6), (a + 6, b + 6)], fill=(0, 0, 0, 255), width=2)
    draw.line([(a - 6, b + 6), (a + 6, b - 6)], fill=(0, 0, 0, 255), width=2)
    return np.asarray(img.convert("RGB"), dtype=np.uint8)


def _circle(draw: object, x: float, y: float, r: float, fill: tuple[int, ...]) -> None:
    cx, cy = _px(x, y)
    rp = r * PX_PER_M
    draw.ellipse([cx - rp, cy - rp, cx + rp, cy + rp], fill=fill)  # type: ignore[attr-defined]


def write_gif(frames: Sequence[npt.NDArray[np.uint8]], path: str | Path, *, fps: int = 10) -> Path:
    """Write frames as an animated GIF (one frame per 100 ms step by default)."""
    from PIL import Image

    if not frames:
        raise ValueError("write_gif: no frames to write")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(f) for f in frames]
    images[0].save(out, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return out


def write_png(frame: npt.NDArray[np.uint8], path: str | Path) -> Path:
    """Write one frame as a PNG."""
    from PIL import Image

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(frame).save(out)
    return out
