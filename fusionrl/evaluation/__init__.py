"""Greedy evaluation of a policy from fixed start configurations (paper Sec. V-B, V-C).

The paper "randomly generated 100 start poses for the robot and the can, evaluated each policy
for each of these start configurations and capture[d] the total return" (Sec. V-B). So that
every model meets the same starts, the 100 configurations are drawn once, by
:func:`draw_configs` with the arena's own sampler, and shipped in
``fusionrl/evaluation/data/eval_configs.json``.

One evaluation runs every configuration at once on the vector backend (one batched forward pass
per step), greedily (argmax Q, ties to the lowest action), with the remote sensors forced off
or on by a sensor set (Fig. 5: "all" vs "robot"). Nothing in it is random except the random
baseline, whose actions come from ``seed``; with the arena's fault model switched off the
results are a function of (policy, configurations, sensors, seed) alone.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fusionrl.core.spec import NUM_ACTIONS

if TYPE_CHECKING:  # torch stays out of import time
    import torch

    from fusionrl.core.config import ArenaConfig

__all__ = [
    "REFERENCES",
    "CONFIG_COLUMNS",
    "DEFAULT_CONFIGS",
    "SENSOR_SETS",
    "WITHIN_M",
    "EvalResult",
    "draw_configs",
    "evaluate",
    "normalised_score",
    "quality",
    "references",
    "stand_still_returns",
    "load_configs",
    "save_configs",
]

# robot (x, y, yaw) then can (x, y): metres and radians in the arena's world frame.
CONFIG_COLUMNS = ("robot_x", "robot_y", "robot_yaw", "can_x", "can_y")
DEFAULT_CONFIGS = Path(__file__).resolve().parent / "data" / "eval_configs.json"
# The seed the shipped file was drawn with (any fixed number; this one is the paper's year).
DEFAULT_CONFIG_SEED = 2017

# Which sensors are present: robot, corner 1, corner 2 (the observation's sensor order).
SENSOR_SETS: dict[str, tuple[bool, bool, bool]] = {
    "all": (True, True, True),
    "robot": (True, False, False),
    "robot+corner1": (True, True, False),
    "robot+corner2": (True, False, True),
}

# Fig. 6 and the text of Sec. V-C: "All methods end in a 10 cm radius ... in more than half".
WITHIN_M = 0.10


# The reference policies every evaluation is shown beside, on the same starts: uniform random
# actions, the scripted controller that knows the true poses (fusionrl/arena/scripted.py), and
# standing still (the start's reward for every step: what a policy that never moves would collect).
REFERENCES = ("random", "scripted", "stand-still")

# A policy is a weights path, a LoadedWeights, a torch module, "random", "scripted", or a plain
# function (scans (B,3,128) float32, present (B,3) bool) -> actions (B,) int.
PolicyFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


class EvalError(ValueError):
    """A bad evaluation input (configurations, sensor set, policy); the message names it."""


# ----------------------------------------------------------------------------- configurations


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
    configs = _check_configs(configs, where=str(path))
    doc = {
        "about": "Fixed start configurations of `fusion eval` (paper Sec. V-B).",
        "generator": f"fusionrl.evaluation.draw_configs({len(configs)}, seed={seed})",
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
    return _check_configs(np.asarray(rows, dtype=np.float64), where=str(p))


def configs_digest(configs: np.ndarray) -> str:
    """A short hash of the configurations, recorded with every result (same starts or not)."""
    data = np.ascontiguousarray(configs, dtype="<f8").tobytes()
    return hashlib.sha256(data).hexdigest()[:16]


def _check_configs(configs: np.ndarray, *, where: str) -> np.ndarray:
    configs = np.asarray(configs, dtype=np.float64)
    if configs.ndim != 2 or configs.shape[1] != len(CONFIG_COLUMNS) or len(configs) == 0:
        raise EvalError(
            f"{where}: configurations must be a non-empty (N, 5) array "
            f"({', '.join(CONFIG_COLUMNS)}), got shape {configs.shape}"
        )
    if not np.all(np.isfinite(configs)):
        raise EvalError(f"{where}: configurations hold non-finite values")
    return configs


# ----------------------------------------------------------------------------- results


# A greedy policy's loops (a failure of the trained policies, docs/learning.md): an observation
# is its scans to the centimetre (missing sensors as absent) with the action taken; an episode
# revisits when an observation-action pair comes again, and ends in a loop when it fails with
# at most LOOP_DISTINCT distinct pairs among its last LOOP_WINDOW steps (a cycle, or pressing on
# a wall); a collision loop has a collision among those steps.
LOOP_WINDOW = 20
LOOP_DISTINCT = 5


class LoopBook:
    """Per-episode revisits, collisions and end-of-episode loops of N parallel episodes.

    Pure: the caller passes each step's scans, presence, actions and collisions."""

    def __init__(self, n: int) -> None:
        self._seen: list[set[bytes]] = [set() for _ in range(n)]
        self._recent: list[list[tuple[bytes, bool]]] = [[] for _ in range(n)]
        self.revisits = np.zeros(n, dtype=np.int64)
        self.collisions = np.zeros(n, dtype=np.int64)

    def step(
        self,
        live: np.ndarray,
        scans: np.ndarray,
        present: np.ndarray,
        actions: np.ndarray,
        collision: np.ndarray,
    ) -> None:
        cm = np.round(np.asarray(scans, dtype=np.float64) * 100.0).astype(np.int32)
        cm[~np.asarray(present, dtype=bool)] = -1
        for i in np.flatnonzero(live).tolist():
            key = cm[i].tobytes() + int(actions[i]).to_bytes(1, "little")
            if key in self._seen[i]:
                self.revisits[i] += 1
            self._seen[i].add(key)
            hit = bool(collision[i])
            self.collisions[i] += hit
            recent = self._recent[i]
            recent.append((key, hit))
            if len(recent) > LOOP_WINDOW:
                recent.pop(0)

    def loops(self, successes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ended in a loop, ended in a collision loop), per episode; a success is neither."""
        loop = np.array(
            [len(r) == LOOP_WINDOW and len({k for k, _ in r}) <= LOOP_DISTINCT
             for r in self._recent], dtype=bool,
        ) & ~np.asarray(successes, dtype=bool)  # fmt: skip
        hit = np.array([any(h for _, h in r) for r in self._recent], dtype=bool)
        return loop, loop & hit


@dataclass
class EvalResult:
    """Per-episode outcomes of one evaluation, in the order of the configurations."""

    returns: np.ndarray  # (N,) float64, undiscounted sum of rewards
    successes: np.ndarray  # (N,) bool, the episode ended with a successful grip
    final_distances: np.ndarray  # (N,) float64 metres, can to grip spot at the episode's end
    lengths: np.ndarray  # (N,) int64 env steps
    sensors: str = "all"
    policy: str = ""
    meta: dict[str, Any] = field(default_factory=dict)
    # the loops of LoopBook, per episode; empty in records written before they were measured
    revisits: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    collisions: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    loops: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    collision_loops: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def summary(self) -> dict[str, float]:
        """The figures of the report's table (and Fig. 4-6), as plain floats, and the loops'
        (where measured): the share of steps that revisit, the share of episodes that end in a
        loop and in a collision loop, the mean collisions per episode."""
        out = summarize(self.returns, self.successes, self.final_distances)
        if len(self.revisits) and len(self.lengths):
            out.update({
                "revisit_share": float(self.revisits.sum() / max(1, self.lengths.sum())),
                "loop_rate": float(np.mean(self.loops)),
                "collision_loop_rate": float(np.mean(self.collision_loops)),
                "mean_collisions": float(np.mean(self.collisions)),
            })  # fmt: skip
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": "fusion.eval/1",
            "policy": self.policy,
            "sensors": self.sensors,
            **self.meta,
            "summary": self.summary(),
            "returns": [float(v) for v in self.returns],
            "successes": [bool(v) for v in self.successes],
            "final_distances_m": [float(v) for v in self.final_distances],
            "lengths": [int(v) for v in self.lengths],
            "revisits": [int(v) for v in self.revisits],
            "collisions": [int(v) for v in self.collisions],
            "loops": [bool(v) for v in self.loops],
            "collision_loops": [bool(v) for v in self.collision_loops],
        }

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> EvalResult:
        known = {
            "schema",
            "policy",
            "sensors",
            "summary",
            "returns",
            "successes",
            "final_distances_m",
            "lengths",
            "revisits",
            "collisions",
            "loops",
            "collision_loops",
        }
        try:
            return cls(
                returns=np.asarray(doc["returns"], dtype=np.float64),
                successes=np.asarray(doc["successes"], dtype=bool),
                final_distances=np.asarray(doc["final_distances_m"], dtype=np.float64),
                lengths=np.asarray(doc.get("lengths", []), dtype=np.int64),
                sensors=str(doc.get("sensors", "all")),
                policy=str(doc.get("policy", "")),
                meta={k: v for k, v in doc.items() if k not in known},
                revisits=np.asarray(doc.get("revisits", []), dtype=np.int64),
                collisions=np.asarray(doc.get("collisions", []), dtype=np.int64),
                loops=np.asarray(doc.get("loops", []), dtype=bool),
                collision_loops=np.asarray(doc.get("collision_loops", []), dtype=bool),
            )
        except KeyError as exc:
            raise EvalError(f"evaluation record lacks {exc.args[0]!r}") from exc


def summarize(
    returns: np.ndarray, successes: np.ndarray, final_distances: np.ndarray
) -> dict[str, float]:
    """Median and interquartile range of the returns (numpy's linear quantiles), success rate,
    share of episodes ending within :data:`WITHIN_M` of the grip spot."""
    r = np.asarray(returns, dtype=np.float64)
    d = np.asarray(final_distances, dtype=np.float64)
    q25, q50, q75 = np.quantile(r, [0.25, 0.5, 0.75])
    return {
        "episodes": float(len(r)),
        "mean_return": float(r.mean()),
        "median_return": float(q50),
        "q25_return": float(q25),
        "q75_return": float(q75),
        "iqr_return": float(q75 - q25),
        "success_rate": float(np.mean(np.asarray(successes, dtype=bool))),
        "within_10cm": float(np.mean(d <= WITHIN_M)),
        "median_final_distance_m": float(np.median(d)),
    }


# ----------------------------------------------------------------------------- policies


def resolve_policy(
    policy: Any, *, device: str = "cpu", seed: int = 0, rule: str = "greedy"
) -> tuple[PolicyFn, dict[str, Any]]:
    """Turn what the caller gave into ``fn(scans, present) -> actions`` plus metadata; a
    network acts under the action ``rule`` (``fusionrl.core.action_rule.choose``), anything else
    only as itself."""
    from fusionrl.core.action_rule import check_rule

    try:
        check_rule(rule)
    except ValueError as exc:
        raise EvalError(str(exc)) from None
    fn, meta = _resolve(policy, device=device, seed=seed, rule=rule)
    if rule != "greedy" and meta["policy_kind"] != "greedy":
        raise EvalError(f"action rule {rule!r} applies to a network's Q-values, not to "
                        f"the {meta['policy_kind']} policy")  # fmt: skip
    if meta["policy_kind"] == "greedy":
        meta = {**meta, "action_rule": rule}
    return fn, meta


def _resolve(policy: Any, *, device: str, seed: int, rule: str) -> tuple[PolicyFn, dict[str, Any]]:
    if isinstance(policy, str) and policy == "scripted":
        return _no_observation_policy, {"policy_kind": "scripted", "architecture": None}
    if isinstance(policy, str) and policy == "random":
        rng = np.random.default_rng(seed)

        def uniform(scans: np.ndarray, present: np.ndarray) -> np.ndarray:
            return rng.integers(0, NUM_ACTIONS, size=len(scans))

        return uniform, {"policy_kind": "random", "architecture": None}
    if isinstance(policy, str | Path):
        path = Path(policy)
        if not path.exists():
            raise EvalError(f"weights file {path} does not exist")
        from fusionrl.models import weights

        try:
            loaded = weights.load(path)
        except (
            ValueError
        ) as exc:  # fusionrl.models.weights.WeightsError: not a weights file we can use
            raise EvalError(f"weights file {path}: {exc}") from exc
        fn, meta = _resolve(loaded, device=device, seed=seed, rule=rule)
        return fn, {**meta, "weights": str(path)}
    import torch

    if isinstance(policy, torch.nn.Module):
        return _greedy(policy, device, rule), {"policy_kind": "greedy", "architecture": None}
    if hasattr(policy, "state_dict") and hasattr(policy, "architecture"):  # LoadedWeights
        from fusionrl.models import weights

        net = weights.build(policy)
        meta = {
            "policy_kind": "greedy",
            "architecture": policy.architecture,
            "weights_version": int(policy.version),
            "learner_step": int(policy.learner_step),
        }
        return _greedy(net, device, rule), meta
    if callable(policy):
        return policy, {"policy_kind": "function", "architecture": None}
    raise EvalError(
        f"policy {policy!r}: expected a weights path, LoadedWeights, torch module, function "
        "or 'random'"
    )


def _no_observation_policy(scans: np.ndarray, present: np.ndarray) -> np.ndarray:
    raise EvalError("the scripted controller acts from the true poses, not from observations")


def _greedy(net: torch.nn.Module, device: str, rule: str) -> PolicyFn:
    from fusionrl.models.policy import greedy

    return greedy(net, device=device, rule=rule)


# ----------------------------------------------------------------------------- rollouts


def _make_vector_env(num_envs: int, config: ArenaConfig, seed: int) -> Any:
    """The batched arena (a seam the unit tests replace with a fake)."""
    from fusionrl.arena import VectorArena

    return VectorArena(num_envs, config=config, seed=seed)


def apply_sensor_set(
    scans: np.ndarray, present: np.ndarray, sensors: str
) -> tuple[np.ndarray, np.ndarray]:
    """Force the sensor set: an absent sensor reads zeros and ``present`` False (as the arena's
    offline sensor does); a sensor the set keeps is left as the arena gave it."""
    keep = np.asarray(sensor_mask(sensors))
    scans = np.where(keep[None, :, None], scans, np.float32(0)).astype(np.float32, copy=False)
    present = np.logical_and(np.asarray(present, dtype=bool), keep[None, :])
    return scans, present


def sensor_mask(sensors: str) -> tuple[bool, bool, bool]:
    try:
        return SENSOR_SETS[sensors]
    except KeyError:
        raise EvalError(f"sensors={sensors!r}: choose one of {', '.join(SENSOR_SETS)}") from None


def evaluate(
    policy: Any,
    *,
    configs: np.ndarray,
    sensors: str = "all",
    seed: int = 0,
    arena: ArenaConfig | None = None,
    device: str = "cpu",
    rule: str = "greedy",
) -> EvalResult:
    """Run ``policy`` once from every configuration, all at once, and collect the outcomes.

    ``policy``: a weights path, ``fusionrl.models.weights.LoadedWeights``, a torch module called as
    ``net(scans, present) -> (B, 7)`` (acted on under the action ``rule``: ``greedy``, the
    paper's argmax, or ``no-undo``, ``fusionrl.core.action_rule.choose``), a function returning
    actions, or ``"random"`` (uniform actions from ``seed``). ``arena`` (default: the arena's
    defaults) sets the rules, time limit and grip tolerance; its fault probabilities are set to 0
    whatever they were, so that only ``sensors`` decides what is missing.
    """
    from fusionrl.core.config import ArenaConfig

    configs = _check_configs(configs, where="configs")
    mask = sensor_mask(sensors)
    act, meta = resolve_policy(policy, device=device, seed=seed, rule=rule)
    random_policy = meta["policy_kind"] == "random"
    scripted = None
    if meta["policy_kind"] == "scripted":
        from fusionrl.arena.scripted import ScriptedDriver

        scripted = ScriptedDriver(len(configs))
    # The fault model is always off: the sensor set alone decides what is missing.
    cfg = (arena or ArenaConfig()).model_copy(
        update={
            "backend": "vector",
            "sensor_offline_episode_p": 0.0,
            "sensor_offline_step_p": 0.0,
            "ray_dropout_p": 0.0,
        }
    )
    n = len(configs)
    env = _make_vector_env(n, cfg, seed)
    returns = np.zeros(n, dtype=np.float64)
    lengths = np.zeros(n, dtype=np.int64)
    successes = np.zeros(n, dtype=bool)
    final_d = np.full(n, np.nan, dtype=np.float64)
    done = np.zeros(n, dtype=bool)
    book = LoopBook(n)
    try:
        obs, info = env.reset(
            seed=seed, options={"robot": configs[:, :3].copy(), "can": configs[:, 3:].copy()}
        )
        if scripted is not None:
            for i in range(n):
                scripted.start(i, configs[i, :3], configs[i, 3:])
        # A guard against an env that never ends: the time limit plus slack.
        for _ in range(cfg.max_episode_steps + 1):
            if done.all():
                break
            scans, present = apply_sensor_set(
                np.asarray(obs["scans"], dtype=np.float32), obs["present"], sensors
            )
            if scripted is None:
                actions = np.asarray(act(scans, present)).astype(np.int64).reshape(n)
            else:  # the true poses of this step (info of the last step or of the reset)
                actions = np.array(
                    [scripted.act(i, info["robot"][i]) if not done[i] else 0 for i in range(n)]
                )
            # Envs already finished keep stepping in their next (autoreset) episode; harmless
            # and ignored, so the batch keeps one shape.
            obs, reward, terminated, truncated, info = env.step(actions)
            live = ~done
            book.step(live, scans, present, actions, np.asarray(info["collision"], dtype=bool))
            if scripted is not None:
                for i in np.flatnonzero(live).tolist():
                    scripted.done(i, int(actions[i]), bool(info["collision"][i]))
            returns[live] += np.asarray(reward, dtype=np.float64)[live]
            lengths[live] += 1
            ended = live & (np.asarray(terminated, bool) | np.asarray(truncated, bool))
            if ended.any():
                dist, succ = _final_values(info, n)
                final_d[ended] = dist[ended]
                successes[ended] = succ[ended]
                done |= ended
    finally:
        env.close()
    if not done.all():
        raise EvalError(
            f"{int((~done).sum())} episodes did not end within {cfg.max_episode_steps} steps"
        )
    meta.update(
        {
            "seed": seed,
            "episodes": n,
            "configs_sha256": configs_digest(configs),
            "sensor_mask": list(mask),
            "max_episode_steps": cfg.max_episode_steps,
            "grip_tolerance_m": cfg.grip_tolerance_m,
        }
    )
    label = (
        "random"
        if random_policy
        else "scripted"
        if scripted is not None
        else str(meta.get("weights", meta.get("architecture") or "policy"))
    )
    loops, collision_loops = book.loops(successes)
    return EvalResult(
        returns, successes, final_d, lengths, sensors=sensors, policy=label, meta=meta,
        revisits=book.revisits, collisions=book.collisions, loops=loops,
        collision_loops=collision_loops,
    )  # fmt: skip


def _final_values(info: dict[str, Any], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Distance and success at the step an episode ended.

    SAME_STEP autoreset: where the arena gives ``final_info`` (gymnasium's convention) the ended
    episode's values are there; the top-level arrays are taken otherwise.
    """
    src = info.get("final_info", info)
    if not isinstance(src, dict) or "distance" not in src:
        src = info
    dist = np.asarray(src["distance"], dtype=np.float64).reshape(n)
    succ = np.asarray(src["success"], dtype=bool).reshape(n)
    return dist, succ


# ----------------------------------------------------------------------------- references


def stand_still_returns(configs: np.ndarray, arena: ArenaConfig | None = None) -> np.ndarray:
    """(N,) return of never moving from each start: the start's reward for every step."""
    from fusionrl.arena import world
    from fusionrl.core.config import ArenaConfig

    configs = _check_configs(configs, where="configs")
    cfg = arena or ArenaConfig()
    per_step = world.distance_rewards(_start_distances(configs)).astype(np.float64)
    return per_step * cfg.max_episode_steps


def _start_distances(configs: np.ndarray) -> np.ndarray:
    from fusionrl.arena import world

    return world.can_distances(configs[:, :3], configs[:, 3:])


def references(
    configs: np.ndarray, *, seed: int = 0, arena: ArenaConfig | None = None
) -> dict[str, Any]:
    """The three references on ``configs``: random and scripted :class:`EvalResult` records and
    the stand-still returns, as ``{"random": ..., "scripted": ..., "stand-still": ndarray}``."""
    return {
        "random": evaluate("random", configs=configs, seed=seed, arena=arena),
        "scripted": evaluate("scripted", configs=configs, seed=seed, arena=arena),
        "stand-still": stand_still_returns(configs, arena),
        "stand-still-within": float(np.mean(_start_distances(configs) <= WITHIN_M)),
    }


def normalised_score(returns: np.ndarray, refs: dict[str, Any]) -> float:
    """Per start (return - random) / (scripted - random), median over the starts: 0 is the
    random policy, 1 the scripted controller. A start where scripted is no better than random
    carries no scale and is left out."""
    rand, script = refs["random"].returns, refs["scripted"].returns
    returns = np.asarray(returns, dtype=np.float64)
    if not (len(rand) == len(script) == len(returns)):
        raise EvalError("quality: the references were run on other starts (counts differ)")
    gap = script - rand
    usable = np.abs(gap) > 1e-9
    score = (returns[usable] - rand[usable]) / gap[usable]
    return float(np.median(score)) if score.size else float("nan")


def quality(result: EvalResult, refs: dict[str, Any]) -> dict[str, float]:
    """How good a policy is, beside the references on the same starts.

    ``normalised_score``: per start (return - random) / (scripted - random), median over the
    starts: 0 is the random policy, 1 the scripted controller. Also the policy's median return,
    share within 10 cm, success rate, and each reference's median return (and the random and
    scripted success rates and shares within 10 cm).
    """
    rand, script = refs["random"], refs["scripted"]
    score = normalised_score(result.returns, refs)
    s = result.summary()
    out = {
        "median_return": s["median_return"],
        "within_10cm": s["within_10cm"],
        "success_rate": s["success_rate"],
        "median_final_distance_m": s["median_final_distance_m"],
        "normalised_score": score,
        "stand_still_median_return": float(np.median(refs["stand-still"])),
        "stand_still_within_10cm": float(refs.get("stand-still-within", float("nan"))),
        "stand_still_success_rate": 0.0,  # a grip that is never tried never succeeds
    }
    for name, ref in (("random", rand), ("scripted", script)):
        rs = ref.summary()
        out[f"{name}_median_return"] = rs["median_return"]
        out[f"{name}_within_10cm"] = rs["within_10cm"]
        out[f"{name}_success_rate"] = rs["success_rate"]
    return out
