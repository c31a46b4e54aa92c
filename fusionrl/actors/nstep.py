"""n-step returns, computed in the actor from each arena's own sequence of one-step transitions.

For arena i at step t the n-step transition is (s_t, a_t, R, s_{t+k}, k) with
R = r_t + gamma r_{t+1} + ... + gamma^(k-1) r_{t+k-1}; the learner's target is
R + gamma^k (1 - terminated) max_a' Q(s_{t+k}, a') (Sec. V's rule with k steps instead of one).
k = n in the middle of an episode. At an episode's end every pending step is emitted with the
k that is left: ``terminated`` (a successful grip: the return is cut there, no bootstrap) or
``truncated`` (the time limit: bootstrapped from the final observation with gamma^k).
``flush`` emits what is still pending when an actor stops, bootstrapped from the newest
observation (a k-step return with k < n is a valid target too), so nothing acted is lost.

n = 1 reproduces the one-step transitions exactly.
"""

from __future__ import annotations

import numpy as np

from fusionrl.core.wire import MAX_BOOTSTRAP_STEPS, Transitions

__all__ = ["NStepReturns"]


class NStepReturns:
    """Turns each vector step's K one-step transitions into the n-step ones that are complete."""

    def __init__(self, num_envs: int, *, n: int, gamma: float) -> None:
        if not 1 <= n <= MAX_BOOTSTRAP_STEPS:
            raise ValueError(f"n: need 1..{MAX_BOOTSTRAP_STEPS} steps, got {n}")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma: need a value in [0, 1], got {gamma}")
        self.num_envs = num_envs
        self.n = n
        self.gamma = gamma
        # per arena: the pending one-step rows (Transitions of length 1), oldest first
        self._pending: list[list[Transitions]] = [[] for _ in range(num_envs)]

    def pending(self) -> int:
        """One-step transitions held back, waiting for their n-th successor."""
        return sum(len(p) for p in self._pending)

    def push(self, step: Transitions) -> Transitions | None:
        """Add one vector step (K rows, arena i in row i); returns the completed n-step rows."""
        if len(step) != self.num_envs:
            raise ValueError(f"push: need {self.num_envs} rows (one per arena), got {len(step)}")
        if self.n == 1:
            return step
        out: list[Transitions] = []
        for i in range(self.num_envs):
            row = step.select(slice(i, i + 1))
            queue = self._pending[i]
            queue.append(row)
            if row.terminated[0] or row.truncated[0]:
                out.extend(self._emit_all(queue, row))
                queue.clear()
            elif len(queue) == self.n:
                out.append(self._emit(queue, 0, row))
                queue.pop(0)
        return Transitions.concat(out) if out else None

    def flush(self) -> Transitions | None:
        """Every pending step, bootstrapped from the newest observation of its arena."""
        out: list[Transitions] = []
        for queue in self._pending:
            if queue:
                out.extend(self._emit_all(queue, queue[-1]))
                queue.clear()
        return Transitions.concat(out) if out else None

    def _emit_all(self, queue: list[Transitions], last: Transitions) -> list[Transitions]:
        return [self._emit(queue, j, last) for j in range(len(queue))]

    def _emit(self, queue: list[Transitions], j: int, last: Transitions) -> Transitions:
        """Row ``queue[j]`` with the discounted rewards up to ``last`` and ``last``'s s'."""
        rewards = np.array([float(q.reward[0]) for q in queue[j:]], dtype=np.float64)
        k = len(rewards)
        ret = float(np.sum(rewards * self.gamma ** np.arange(k)))
        first = queue[j]
        return Transitions(
            scans_mm=first.scans_mm,
            present=first.present,
            action=first.action,
            reward=np.array([ret], dtype=np.float32),
            next_scans_mm=last.next_scans_mm,
            next_present=last.next_present,
            terminated=last.terminated.copy(),
            truncated=last.truncated.copy(),
            weights_version=first.weights_version,
            episode_id=first.episode_id,
            episode_step=first.episode_step,
            bootstrap_steps=np.array([k], dtype=np.uint8),
            demo=first.demo,  # the action is the first step's, and so is its demonstrator
            can_robot=first.can_robot,  # the privileged view of s, the first step's state
            # the previous action of s (the first step's) and of s' (the last step's action)
            prev_action=(
                None
                if first.prev_action is None or last.prev_action is None
                else np.array([[first.prev_action[0, 0], last.prev_action[0, 1]]], np.uint8)
            ),
        )
