"""One actor step, pure of transport: K arenas, one batched action choice, K transitions.

:meth:`ActorStep.step` is what every acting loop does once: given the policy and the learner's
step, it picks an epsilon (Sec. V's annealing on the learner's step), hides sensors from the
policy (``actor.hide_remote_p``), acts with one forward pass, lets the scripted controller
drive the guided arenas (:mod:`fusionrl.actors.guide`), steps the K arenas of a
:class:`fusionrl.arena.VectorArena`, turns the step into K one-step transitions and those into
the n-step transitions that are complete (:mod:`fusionrl.actors.nstep`), and returns them with the
episodes that just ended. No zenoh, no clock of its own: ``fusionrl.actors.actor.actor_loop`` (the
distributed actor), ``fusionrl.app.probe`` (one process) and ``fusion bench actor`` call it.

The vector env autoresets in SAME_STEP mode: when arena i ends at a step, ``obs[i]`` is already
the first observation of its next episode, so the successor s' of that transition is
``info["final_obs"][i]``, never ``obs[i]``. ``terminated`` (a successful grip: no bootstrap; a
collision costs -1 but does not end the episode) and ``truncated`` (the 100-step limit of
Sec. V: bootstrap) travel separately.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from fusionrl.arena import world
from fusionrl.core.config import ActorConfig
from fusionrl.core.spec import PREV_NONE
from fusionrl.core.wire import Transitions, scans_to_mm

__all__ = [
    "ActorStep",
    "Episode",
    "EpisodeBook",
    "NetworkPolicy",
    "ActorPolicy",
    "ActorStepResult",
    "assemble_transitions",
    "ended_values",
    "successor_obs",
]

# Episode ids are actor_index << 40 | counter, unique across actors (docs/architecture.md,
# "Message rules").
# The counter starts at a block derived from the wall clock, so a restarted actor with the same
# index does not reuse its predecessor's ids (2**20 episodes per second of earlier runtime).
_EPISODE_INDEX_SHIFT = 40
_EPISODE_BLOCK_SHIFT = 20


def successor_obs(
    next_obs: Mapping[str, np.ndarray], info: Mapping[str, Any]
) -> dict[str, np.ndarray]:
    """s' of each env: ``next_obs`` with rows of ended envs replaced by ``info["final_obs"]``.

    Accepts the contract's form (``final_obs`` a dict of (K, ...) arrays, rows valid where
    ``info["_final_obs"]``) and Gymnasium's SyncVectorEnv form (an object array of per-env dicts).
    """
    out = {k: np.array(v, copy=True) for k, v in next_obs.items()}
    if "final_obs" not in info:
        return out
    mask = np.asarray(info.get("_final_obs", np.zeros(len(out["scans"]), bool)), dtype=bool)
    final = info["final_obs"]
    for i in np.flatnonzero(mask):
        for key in out:
            if isinstance(final, Mapping):
                out[key][i] = np.asarray(final[key])[i]
            else:
                out[key][i] = np.asarray(final[i][key])
    return out


def ended_values(
    info: Mapping[str, Any], key: str, ended: np.ndarray, default: float = 0.0
) -> np.ndarray:
    """Per-env ``key`` at the final step of ended envs (``final_info`` first, then ``info``)."""
    values = np.full(ended.shape[0], default, dtype=np.float64)
    final_info = info.get("final_info")
    if isinstance(final_info, Mapping) and key in final_info:
        source = np.asarray(final_info[key], dtype=np.float64)
    elif key in info:
        source = np.asarray(info[key], dtype=np.float64)
    else:
        return values
    values[ended] = source[ended]
    return values


def assemble_transitions(
    obs: Mapping[str, np.ndarray],
    actions: np.ndarray,
    reward: np.ndarray,
    next_obs: Mapping[str, np.ndarray],
    terminated: np.ndarray,
    truncated: np.ndarray,
    *,
    weights_version: int,
    episode_ids: np.ndarray,
    episode_steps: np.ndarray,
    demo: np.ndarray | None = None,
    can_robot: np.ndarray | None = None,
    prev_action: np.ndarray | None = None,
) -> Transitions:
    """K transitions (s, a, r, s', terminated, truncated) of one vector step, on the wire's dtypes.

    ``next_obs`` must already be the successor (see :func:`successor_obs`). Scans go from
    metres to uint16 millimetres here (the wire and the replay store millimetres).
    ``can_robot`` (K, 2): the can in the robot's frame at s, the simulator's privileged view
    (``actor.privileged``), or None. ``prev_action`` (K,): the action taken before s in its
    episode (``PREV_NONE``: none), for a network that reads it, or None; that of s' is
    ``actions``.
    """
    k = int(np.asarray(actions).shape[0])
    return Transitions(
        scans_mm=scans_to_mm(obs["scans"]),
        present=np.asarray(obs["present"]).astype(bool),
        action=np.asarray(actions, dtype=np.uint8),
        reward=np.asarray(reward, dtype=np.float32),
        next_scans_mm=scans_to_mm(next_obs["scans"]),
        next_present=np.asarray(next_obs["present"]).astype(bool),
        terminated=np.asarray(terminated, dtype=bool),
        truncated=np.asarray(truncated, dtype=bool),
        weights_version=np.full(k, weights_version, dtype=np.uint32),
        episode_id=np.asarray(episode_ids, dtype=np.uint64).copy(),
        episode_step=np.asarray(episode_steps, dtype=np.uint16).copy(),
        bootstrap_steps=np.ones(k, dtype=np.uint8),
        demo=None if demo is None else np.asarray(demo, dtype=bool).copy(),
        can_robot=None if can_robot is None else np.asarray(can_robot, dtype=np.float32).copy(),
        prev_action=(
            None
            if prev_action is None
            else np.stack((np.asarray(prev_action), np.asarray(actions)), axis=1).astype(np.uint8)
        ),
    )


class EpisodeBook:
    """Per-env episode ids, step counters and returns; hands out a new id when an episode ends."""

    def __init__(self, num_envs: int, *, actor_index: int, block: int | None = None) -> None:
        if not 0 <= actor_index < (1 << 23):
            raise ValueError(f"actor_index must be in 0..{(1 << 23) - 1}, got {actor_index}")
        if block is None:
            block = int(time.time()) % (1 << (_EPISODE_INDEX_SHIFT - _EPISODE_BLOCK_SHIFT))
        self._next = (actor_index << _EPISODE_INDEX_SHIFT) | (block << _EPISODE_BLOCK_SHIFT)
        self.ids = np.arange(self._next, self._next + num_envs, dtype=np.uint64)
        self._next += num_envs
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self.returns = np.zeros(num_envs, dtype=np.float64)

    def advance(self, reward: np.ndarray, ended: np.ndarray) -> list[tuple[float, int]]:
        """Account one step; returns (return, length) of each episode that just ended."""
        self.returns += reward
        self.steps += 1
        finished = [(float(self.returns[i]), int(self.steps[i])) for i in np.flatnonzero(ended)]
        for i in np.flatnonzero(ended):
            self.ids[i] = self._next
            self._next += 1
            self.steps[i] = 0
            self.returns[i] = 0.0
        return finished


class ActorPolicy(Protocol):
    """What the step acts with: ``act`` on (K, ...) observations; ``version`` labels the
    transitions; while not ``ready`` (no weights yet) the step explores with epsilon 1."""

    version: int

    @property
    def ready(self) -> bool: ...

    def act(
        self, obs: Mapping[str, np.ndarray], epsilon: float, rng: np.random.Generator
    ) -> np.ndarray: ...


class NetworkPolicy:
    """A Q-network, its weights version and the learner step it came from.

    Version 0 and no network: act uniformly at random (no weights have arrived yet).
    """

    def __init__(self, num_actions: int) -> None:
        self.num_actions = num_actions
        self.net: Any = None
        self.architecture: str | None = None
        self.version = 0
        self.learner_step = 0
        self.source = "none"

    @property
    def ready(self) -> bool:
        return self.net is not None

    def load(self, loaded: Any, *, source: str) -> None:
        """Act with decoded weights (``fusionrl.models.weights``), in eval mode."""
        from fusionrl.models import weights as model_weights

        if self.net is not None and loaded.architecture == self.architecture:
            self.net.load_state_dict(loaded.state_dict)
        else:
            self.net = model_weights.build(loaded)
            self.architecture = loaded.architecture
        self.net.eval()
        self.version = int(loaded.version)
        self.learner_step = int(loaded.learner_step)
        self.source = source

    def act(
        self, obs: Mapping[str, np.ndarray], epsilon: float, rng: np.random.Generator
    ) -> np.ndarray:
        from fusionrl.actors.exploration import epsilon_greedy
        from fusionrl.models.policy import q_values, takes_prev_action

        k = int(np.asarray(obs["scans"]).shape[0])
        if self.net is None:
            return rng.integers(0, self.num_actions, size=k, dtype=np.int64)
        prev = None
        if takes_prev_action(self.net):
            if "prev_action" not in obs:
                raise ValueError(
                    f"{self.architecture}: reads the previous action, and the actor records "
                    "none (learner.architecture must be this network's)"
                )
            prev = obs["prev_action"]
        q = q_values(self.net, obs["scans"], obs["present"], prev_action=prev)
        return epsilon_greedy(q, epsilon, rng, num_actions=self.num_actions)


@dataclass(frozen=True)
class Episode:
    """One episode that ended at this step."""

    episode_return: float
    env_steps: int
    success: bool


@dataclass
class ActorStepResult:
    """What one vector step gave: the n-step transitions now complete (None: none yet), the
    episodes that ended, the epsilon acted with, the sensors as recorded and as the policy saw
    them (K, S)."""

    transitions: Transitions | None
    episodes: list[Episode]
    epsilon: float
    present: np.ndarray
    seen: np.ndarray
    env_steps: int


@dataclass
class _Seconds:
    """Wall time spent in each phase of the steps so far (``fusion bench actor``)."""

    act: float = 0.0
    env_step: float = 0.0
    assemble: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return {"act": self.act, "env_step": self.env_step, "assemble": self.assemble}


class ActorStep:
    """K arenas' acting state (observations, episodes, n-step queues, guidance, hiding)."""

    def __init__(
        self,
        env: Any,
        cfg: ActorConfig,
        *,
        gamma: float,
        rng: np.random.Generator,
        actor_index: int = 0,
        episode_block: int | None = None,
        privileged: bool = False,
        prev_action: bool = False,
    ) -> None:
        """``privileged``: record the simulator's view of where the can is with each transition
        (for the learner's auxiliary loss, ``learner.aux_weight``); never a policy input.
        ``prev_action``: record each transition's previous actions (of s and of s') and feed
        the policy each arena's action taken last, for a network that reads it
        (``learner.takes_prev_action``)."""
        from fusionrl.actors.exploration import SensorHiding, schedule_from_config
        from fusionrl.actors.guide import Guide
        from fusionrl.actors.nstep import NStepReturns

        k = int(env.num_envs)
        self.env = env
        self.num_envs = k
        self.rng = rng
        self.schedule = schedule_from_config(cfg, actor_index=actor_index)
        self.book = EpisodeBook(k, actor_index=actor_index, block=episode_block)
        self.returns = NStepReturns(k, n=cfg.n_step, gamma=gamma)
        self.guide = Guide.from_config(k, cfg, rng)
        self.hiding = SensorHiding(k, p=cfg.hide_remote_p, rng=rng)
        self.seconds = _Seconds()
        self.privileged = privileged
        self.records_prev = prev_action
        # each arena's action taken last in its episode (PREV_NONE at an episode's start)
        self.prev_action = np.full(k, PREV_NONE, dtype=np.int64)
        self.env_steps = 0  # over all K arenas, since construction
        self.obs: dict[str, np.ndarray] = {}

    def reset(self, seed: int | None = None) -> None:
        """First observations of the K arenas; which of the first episodes are guided."""
        self.obs, _info = self.env.reset(seed=seed)
        self.prev_action.fill(PREV_NONE)
        self.guide.new_episodes(np.arange(self.num_envs), *self.env.poses(), learner_step=0)

    def step(self, policy: ActorPolicy, *, learner_step: int) -> ActorStepResult:
        """Act once in every arena with ``policy`` at the learner's ``learner_step``."""
        t0 = time.perf_counter()
        obs, guide, hiding = self.obs, self.guide, self.hiding
        epsilon = self.schedule(learner_step) if policy.ready else 1.0
        seen = {**obs, "present": hiding.apply(obs["present"])} if hiding.enabled else obs
        if self.records_prev:
            seen = {**seen, "prev_action": self.prev_action}
        actions = policy.act(seen, epsilon, self.rng)
        demo = None
        if guide.enabled:  # guided episodes: the scripted controller's actions
            actions = guide.override(actions, self.env.poses()[0])
            demo = guide.expert.copy()  # its own actions: demonstrations (learner.demo_margin_*)
        # the privileged view of s (before the step moves anything), for the auxiliary loss
        can_robot = world.can_in_robot_frame(*self.env.poses()) if self.privileged else None
        t1 = time.perf_counter()
        # Ended arenas have already reset (SAME_STEP).
        next_obs, reward, terminated, truncated, info = self.env.step(actions)
        t2 = time.perf_counter()
        ended = np.asarray(terminated, bool) | np.asarray(truncated, bool)
        prev_of_s = self.prev_action.copy() if self.records_prev else None
        self.prev_action = np.where(ended, PREV_NONE, np.asarray(actions, dtype=np.int64))
        hiding.new_episodes(np.flatnonzero(ended))
        if guide.enabled:
            guide.observe(actions, info["collision"])
            if ended.any():
                guide.new_episodes(
                    np.flatnonzero(ended), *self.env.poses(), learner_step=learner_step
                )
        one_step = assemble_transitions(
            obs,
            actions,
            reward,
            successor_obs(next_obs, info),
            terminated,
            truncated,
            weights_version=policy.version,
            episode_ids=self.book.ids,
            episode_steps=self.book.steps,
            demo=demo,
            can_robot=can_robot,
            prev_action=prev_of_s,
        )
        complete = self.returns.push(one_step)  # the n-step rows now complete
        successes = ended_values(info, "success", ended)
        episodes = [
            Episode(ret, length, bool(successes[i]))
            for (ret, length), i in zip(
                self.book.advance(reward, ended), np.flatnonzero(ended), strict=True
            )
        ]
        self.obs = next_obs
        self.env_steps += self.num_envs
        self.seconds.act += t1 - t0
        self.seconds.env_step += t2 - t1
        self.seconds.assemble += time.perf_counter() - t2
        return ActorStepResult(
            transitions=complete,
            episodes=episodes,
            epsilon=epsilon,
            present=np.asarray(obs["present"]).astype(bool),
            seen=np.asarray(seen["present"]),
            env_steps=self.num_envs,
        )

    def flush(self) -> Transitions | None:
        """What the n-step queues still hold, as shorter returns: nothing acted is lost."""
        return self.returns.flush()

    def guided_share(self) -> float:
        return self.guide.share()
