"""The fixed start configurations every evaluation runs from (paper Sec. V-B).

The paper "randomly generated 100 start poses for the robot and the can, evaluated each policy
for each of these start configurations and capture[d] the total return" (Sec. V-B). So that
every model meets the same starts, the 100 configurations are drawn once, by
:func:`draw_configs` with the arena's own sampler, and shipped in
``fusionrl/evaluation/data/eval_configs.json``; ``fusion starts`` draws fresh ones.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from fusionrl.evaluation.errors import EvalError

__all__ = [
    "CONFIG_COLUMNS",
    "DEFAULT_CONFIGS",
    "DEFAULT_CONFIG_SEED",
    "check_configs",
    "configs_digest",
    "draw_configs",
    "load_configs",
    "save_configs",
]

# robot (x, y, yaw) then can (x, y): metres and radians in the arena's world frame.
CONFIG_COLUMNS = ("robot_x", "robot_y", "robot_yaw", "can_x", "can_y")
DEFAULT_CONFIGS = Path(__file__).resolve().parent / "data" / "eval_configs.json"
# The seed the shipped file was drawn with (any fixed number; this one is the paper's year).
DEFAULT_CONFIG_SEED = 2017


def draw_configs(n: int, seed: int) -> np.ndarray:
    """Draw ``n`` collision-free start configurations with the arena's own sampler.

    One env reset with ``seed`` and then reset ``n - 1`` more times continues one random
    stream, so the result depends on ``(n, seed)`` only and the first ``k`` rows of a longer draw
    equal a draw of ``k``.
    """
    if n < 1:
        raise EvalError(f"n={n}: need at least one configuration")
    from fusionrl.arena import SearchPickEnv
    from fusionrl.core.config import ArenaConfig

    env = SearchPickEnv(backend="vector", config=ArenaConfig())
    rows = []
    try:
        for i in range(n):
            _, info = env.reset(seed=seed if i == 0 else None)
            robot = np.asarray(info["robot"], dtype=np.float64).reshape(3)
            can = np.asarray(info["can"], dtype=np.float64).reshape(2)
            rows.append(np.concatenate([robot, can]))
    finally:
        env.close()
    return np.stack(rows)


def save_configs(path: str | Path, configs: np.ndarray, *, seed: int | None = None) -> None:
    """Write configurations as JSON (the shipped data file's format)."""
    configs = check_configs(configs, where=str(path))
    doc = {
        "about": "Fixed start configurations of `fusion eval` (paper Sec. V-B).",
        "generator": f"fusionrl.evaluation.starts.draw_configs({len(configs)}, seed={seed})",
        "seed": seed,
        "columns": list(CONFIG_COLUMNS),
        "configs": [[float(v) for v in row] for row in configs],
    }
    Path(path).write_text(json.dumps(doc, indent=1) + "\n")


def load_configs(path: str | Path | None = None) -> np.ndarray:
    """The fixed start configurations, (N, 5) float64: robot x, y, yaw, can x, y.

    ``path`` defaults to the shipped ``fusionrl/evaluation/data/eval_configs.json``. A file may be
    this JSON format (an object with ``configs``, or a bare list of rows).
    """
    p = Path(path) if path is not None else DEFAULT_CONFIGS
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError as exc:
        raise EvalError(f"configs file {p} does not exist") from exc
    except json.JSONDecodeError as exc:
        raise EvalError(f"configs file {p} is not JSON: {exc}") from exc
    rows = doc["configs"] if isinstance(doc, dict) and "configs" in doc else doc
    return check_configs(np.asarray(rows, dtype=np.float64), where=str(p))


def configs_digest(configs: np.ndarray) -> str:
    """A short hash of the configurations, recorded with every result (same starts or not)."""
    data = np.ascontiguousarray(configs, dtype="<f8").tobytes()
    return hashlib.sha256(data).hexdigest()[:16]


def check_configs(configs: np.ndarray, *, where: str) -> np.ndarray:
    """``configs`` as a non-empty, finite (N, 5) float64 array, or an :class:`EvalError` naming
    ``where``."""
    configs = np.asarray(configs, dtype=np.float64)
    if configs.ndim != 2 or configs.shape[1] != len(CONFIG_COLUMNS) or len(configs) == 0:
        raise EvalError(
            f"{where}: configurations must be a non-empty (N, 5) array "
            f"({', '.join(CONFIG_COLUMNS)}), got shape {configs.shape}"
        )
    if not np.all(np.isfinite(configs)):
        raise EvalError(f"{where}: configurations hold non-finite values")
    return configs
