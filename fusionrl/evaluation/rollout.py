"""Greedy roll-outs of a policy from fixed start configurations (paper Sec. V-B, V-C).

One evaluation runs every configuration at once on the vector backend (one batched forward pass
per step), greedily (argmax Q, ties to the lowest action) or under an action rule, with the
remote sensors forced off or on by a sensor set (Fig. 5: "all" vs "robot"), and optionally with
every episode's corner scans taken from another episode of the batch (``corners="swapped"``: does
the policy use the corner lidars?). Nothing in it is random except the random baseline, whose
actions come from ``seed``, and the swap's pairing, drawn from ``seed``; with the arena's fault
model switched off the results are a function of (policy, configurations, sensors, corners,
seed) alone.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Final, Literal, get_args

import numpy as np

from fusionrl.core.spec import SENSOR_SETS
from fusionrl.evaluation.errors import EvalError
from fusionrl.evaluation.policies import resolve_policy
from fusionrl.evaluation.scores import EvalResult
from fusionrl.evaluation.starts import check_configs, configs_digest

if TYPE_CHECKING:
    from fusionrl.core.config import ArenaConfig

__all__ = [
    "CORNERS",
    "LOOP_DISTINCT",
    "LOOP_WINDOW",
    "CornerSwap",
    "Corners",
    "LoopBook",
    "apply_sensor_set",
    "corner_pairing",
    "evaluate",
    "sensor_mask",
]

# Whose corner scans an episode's policy sees: its own (the default, the paper's evaluation), or
# those that another episode of the batch observes at the same step (CornerSwap).
Corners = Literal["own", "swapped"]
CORNERS: Final[tuple[str, ...]] = get_args(Corners)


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
            [
                len(r) == LOOP_WINDOW and len({k for k, _ in r}) <= LOOP_DISTINCT
                for r in self._recent
            ],
            dtype=bool,
        ) & ~np.asarray(successes, dtype=bool)
        hit = np.array([any(h for _, h in r) for r in self._recent], dtype=bool)
        return loop, loop & hit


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
    """Which sensors the set keeps: robot, corner 1, corner 2."""
    try:
        return SENSOR_SETS[sensors]
    except KeyError:
        raise EvalError(f"sensors={sensors!r}: choose one of {', '.join(SENSOR_SETS)}") from None


def corner_pairing(n: int, seed: int) -> np.ndarray:
    """(n,) int64: the fixed pairing of ``corners="swapped"``, episode i sees the corners of
    episode ``pairing[i]``. A derangement (a permutation with no fixed point), uniform among
    them: ``np.random.default_rng(seed).permutation(n)`` drawn again until no i maps to itself
    (about e draws on average). The same (n, seed) gives the same pairing."""
    if n < 2:
        raise EvalError(
            f"corners='swapped' needs at least 2 episodes (each one sees another's corner "
            f"scans); got {n}"
        )
    rng = np.random.default_rng(seed)
    index = np.arange(n)
    while True:
        pairing = rng.permutation(n)
        if not np.any(pairing == index):
            return pairing.astype(np.int64)


class CornerSwap:
    """Each episode's corner scans replaced by those of its partner (``pairing[i]``) at the same
    step, its own robot scan and presence flags kept (the corners still say present).

    All episodes run in lockstep, so the partner's scans of this step are at hand. Once the
    partner's episode has ended (its arena steps on in a next episode, which belongs to no one),
    the last corner scans it observed (those of its last step) are held for the rest of the
    episode. Pure: the caller passes each step's scans and which episodes are still live."""

    def __init__(self, pairing: np.ndarray) -> None:
        self.pairing = np.asarray(pairing, dtype=np.int64)
        n = len(self.pairing)
        if sorted(self.pairing.tolist()) != list(range(n)) or np.any(self.pairing == np.arange(n)):
            raise EvalError("corner pairing: expected a permutation of 0..n-1 with no fixed point")
        self._held: np.ndarray | None = None

    def step(
        self, scans: np.ndarray, present: np.ndarray, live: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(scans the policy sees, presence): rows' corners (sensors 1 and 2) from their
        partners, the partners' held scans where their episodes have ended."""
        scans = np.asarray(scans, dtype=np.float32)
        if len(scans) != len(self.pairing):
            raise EvalError(f"corner swap: {len(scans)} rows for {len(self.pairing)} partners")
        corners = scans[:, 1:]
        if self._held is None:
            self._held = corners.copy()
        else:
            live = np.asarray(live, dtype=bool)
            self._held[live] = corners[live]
        out = scans.copy()
        out[:, 1:] = self._held[self.pairing]
        return out, np.asarray(present, dtype=bool)


def evaluate(
    policy: Any,
    *,
    configs: np.ndarray,
    sensors: str = "all",
    seed: int = 0,
    arena: ArenaConfig | None = None,
    device: str = "cpu",
    rule: str = "greedy",
    corners: str = "own",
) -> EvalResult:
    """Run ``policy`` once from every configuration, all at once, and collect the outcomes.

    ``policy``: a weights path, ``fusionrl.models.weights.LoadedWeights``, a torch module called as
    ``net(scans, present) -> (B, 7)`` (acted on under the action ``rule``: ``greedy``, the
    paper's argmax, or ``no-undo``, ``fusionrl.core.action_rule.choose``), a function returning
    actions, or ``"random"`` (uniform actions from ``seed``). ``arena`` (default: the arena's
    defaults) sets the rules, time limit and grip tolerance; its fault probabilities are set to 0
    whatever they were, so that only ``sensors`` decides what is missing.

    ``corners``: ``own`` (the default), or ``swapped``: every episode's policy sees, in place of
    its own two corner scans, those that episode ``corner_pairing(n, seed)[i]`` observes at the
    same step (:class:`CornerSwap`; held once that episode has ended), with its own robot scan
    and presence flags; the arena, reward and success stay the episode's own. The record says so
    (``corners``, ``corner_pairing``, ``corner_partners``). It needs 2 episodes or more and a
    policy that reads observations (not ``random`` or ``scripted``).
    """
    from fusionrl.core.config import ArenaConfig

    configs = check_configs(configs, where="configs")
    mask = sensor_mask(sensors)
    if corners not in CORNERS:
        raise EvalError(f"corners={corners!r}: choose one of {', '.join(CORNERS)}")
    act, meta = resolve_policy(policy, device=device, seed=seed, rule=rule)
    random_policy = meta["policy_kind"] == "random"
    swap = None
    if corners == "swapped":
        if meta["policy_kind"] in ("random", "scripted"):
            raise EvalError(
                f"corners='swapped' changes what a policy observes; the "
                f"{meta['policy_kind']} policy observes nothing"
            )
        swap = CornerSwap(corner_pairing(len(configs), seed))
    scripted = None
    if meta["policy_kind"] == "scripted":
        from fusionrl.arena.scripted import ScriptedDriver

        scripted = ScriptedDriver(len(configs))
    # The fault model is always off: the sensor set alone decides what is missing.
    cfg = (arena or ArenaConfig()).fault_free()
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
        feedback = getattr(act, "feedback", None)  # a rule that must know (no-loop)
        # A guard against an env that never ends: the time limit plus slack.
        for _ in range(cfg.max_episode_steps + 1):
            if done.all():
                break
            raw, raw_present = np.asarray(obs["scans"], dtype=np.float32), obs["present"]
            if swap is not None:  # the partners' corners, before the sensor set masks them
                raw, raw_present = swap.step(raw, raw_present, ~done)
            scans, present = apply_sensor_set(raw, raw_present, sensors)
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
            if feedback is not None:
                feedback(np.asarray(info["collision"], bool), np.asarray(info["success"], bool))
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
    if swap is not None:  # a record of the own corners stays as it always was
        meta.update(
            {
                "corners": "swapped",
                "corner_pairing": f"derangement, seed {seed}",
                "corner_partners": swap.pairing.tolist(),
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
        returns,
        successes,
        final_d,
        lengths,
        sensors=sensors,
        policy=label,
        meta=meta,
        revisits=book.revisits,
        collisions=book.collisions,
        loops=loops,
        collision_loops=collision_loops,
    )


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
