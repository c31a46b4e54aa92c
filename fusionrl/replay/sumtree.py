"""A sum tree over the replay's slots: proportional sampling in O(n log N), vectorised.

Schaul et al., "Prioritized Experience Replay" (ICLR 2016), Appendix B.2.1: every leaf holds a
slot's priority, every inner node the sum of its children, so the root is the total and a
prefix-sum search from the root finds the slot that a mass ``u`` in ``[0, total)`` falls in.
Here the tree is one float64 array in heap order (node ``i`` has children ``2i`` and
``2i + 1``; the leaves are ``L..2L-1`` for ``L`` the capacity rounded up to a power of two), and
both operations run over a whole batch at once, one numpy step per tree level: ``log2 L`` steps
(20 at 1M slots), not ``n log L`` Python iterations.

Parents are recomputed from their children, never adjusted by a difference, so rounding never
accumulates however many updates the tree sees. Pure numpy; tested alone
(tests/unit/test_replay_priority.py).
"""

from __future__ import annotations

import numpy as np


class SumTree:
    """Priorities of ``capacity`` slots (all 0 at first) and their prefix-sum search."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity={capacity} must be >= 1")
        self.capacity = capacity
        self._leaves = 1 << (capacity - 1).bit_length()
        self._depth = self._leaves.bit_length() - 1
        self._tree = np.zeros(2 * self._leaves, dtype=np.float64)

    @property
    def total(self) -> float:
        """The sum of every slot's priority (the root)."""
        return float(self._tree[1])

    @property
    def nbytes(self) -> int:
        return int(self._tree.nbytes)

    def get(self, slots: np.ndarray) -> np.ndarray:
        """The priorities of ``slots`` (a copy)."""
        return self._tree[self._leaves + np.asarray(slots, dtype=np.int64)]

    def clear(self) -> None:
        self._tree.fill(0.0)

    def update(self, slots: np.ndarray, priorities: np.ndarray | float) -> None:
        """Set the priorities of ``slots`` in one pass up the tree (``log2 L`` numpy steps).

        Where a slot appears twice, one of its values is kept; the sums stay consistent either
        way because every parent is recomputed from its two children.
        """
        idx = np.asarray(slots, dtype=np.int64) + self._leaves
        if idx.size == 0:
            return
        values = np.broadcast_to(np.asarray(priorities, dtype=np.float64), idx.shape)
        if not (np.isfinite(values).all() and values.min() >= 0.0):
            raise ValueError("priorities must be finite and >= 0")
        if idx.min() < self._leaves or idx.max() >= self._leaves + self.capacity:
            raise IndexError(f"slots outside 0..{self.capacity - 1}")
        tree = self._tree
        tree[idx] = values
        for _ in range(self._depth):
            idx >>= 1
            tree[idx] = tree[2 * idx] + tree[2 * idx + 1]

    def find(self, mass: np.ndarray) -> np.ndarray:
        """For each ``mass`` in ``[0, total]``, the slot whose prefix-sum interval holds it.

        The search goes right when the mass reaches past the left subtree and the right one is
        not empty, else left: so it ends on a slot of priority > 0 whenever the total is > 0,
        even where float rounding puts a mass at or past the total.
        """
        u = np.array(mass, dtype=np.float64)
        idx = np.ones(u.shape, dtype=np.int64)
        tree = self._tree
        for _ in range(self._depth):
            left = 2 * idx
            left_sum = tree[left]
            go_right = (u >= left_sum) & (tree[left + 1] > 0.0)
            u -= np.where(go_right, left_sum, 0.0)
            idx = left + go_right
        return idx - self._leaves

    def sample(self, n: int, rng: np.random.Generator, *, strata: int | None = None) -> np.ndarray:
        """``n`` slots drawn with probability proportional to priority, stratified.

        The total is cut into ``strata`` (default ``n``) equal segments and every consecutive
        run of ``strata`` draws takes one mass uniformly in each segment (the paper's
        Appendix B.2.1: k segments for a minibatch of k). A draw from a segment taken at random
        has P(i) = p_i / total; the runs spread each minibatch over the whole table (slots are
        in insertion order) with less variance than independent draws.
        """
        total = self.total
        if not total > 0.0:
            raise ValueError(f"cannot sample {n} from a tree of total priority {total}")
        k = strata or n
        segment = np.arange(n, dtype=np.float64) % k
        return self.find((segment + rng.random(n)) * (total / k))
