"""The FIFO table: preallocated arrays, observations stored once, oldest transitions go first.

Layout (docs/replay.md has the byte counts). Two rings:

* an **observation ring** of ``obs_rows`` rows: ``scans_mm`` uint16 (S, B) and ``present``
  bool (S,), plus ``row_last_ref`` (int64): the newest transition sequence number that
  references the row;
* a **transition ring** of ``capacity`` slots: action, reward, terminated, truncated, weights
  version, episode id and step, and two int32 row indices, ``obs_row`` and ``next_row``.

Every transition writes its next observation into a fresh row. Its own observation is a
reference to the next-observation row of its predecessor in the same ``(sender, episode_id)``
when the episode continues (step + 1), the row is still recent (``link_window_rows``) and the
bytes are equal; otherwise (the first step of an episode, after a loss or a gap) it writes its
own observation into a fresh row too. This is the DQN-lineage trick of storing each frame once.

Eviction is FIFO in transition order and has two causes: the transition ring is full
(``capacity``), or a row about to be recycled is still referenced. In the second case every
transition up to the row's ``row_last_ref`` is evicted first, so **no stored transition ever
points at a recycled row**. With episodes longer than ``1 / (obs_rows / capacity - 1)`` steps
the row bound never binds in steady state and the table is a plain bounded FIFO of
``capacity``; with shorter episodes it holds at least :attr:`Storage.guaranteed_size`.

Not thread-safe: the service serialises insert and gather with one lock.
"""

from __future__ import annotations

import numpy as np

from fusionrl.core.spec import PREV_NONE
from fusionrl.core.wire import NUM_BEAMS, NUM_SENSORS, Transitions

# Per-transition fields of the transition ring, with their dtypes (row indices come apart).
TRANSITION_FIELDS: tuple[tuple[str, type], ...] = (
    ("action", np.uint8),
    ("reward", np.float32),
    ("terminated", np.bool_),
    ("truncated", np.bool_),
    ("weights_version", np.uint32),
    ("episode_id", np.uint64),
    ("episode_step", np.uint16),
    ("bootstrap_steps", np.uint8),
    # the scripted controller's actions (fusionrl/actors/guide.py): False where a batch carried none
    ("demo", np.bool_),
    # the simulator's privileged view, the can in the robot's frame (wire.Transitions.can_robot):
    # NaN where a batch carried none
    ("can_robot_x", np.float32),
    ("can_robot_y", np.float32),
    # the actions taken just before s and just before s' (wire.Transitions.prev_action, columns
    # 0 and 1): PREV_NONE where a batch carried none
    ("prev_action", np.uint8),
    ("next_prev_action", np.uint8),
)
# The fields a batch may lack, and what a slot holds then.
OPTIONAL_FIELDS = {
    "demo": False,
    "can_robot_x": np.nan,
    "can_robot_y": np.nan,
    "prev_action": PREV_NONE,
    "next_prev_action": PREV_NONE,
}

# Most episode chains remembered per table; older ones are pruned (they can no longer link).
_MAX_CHAINS = 65_536


class Storage:
    """Preallocated FIFO table of transitions with observations stored once.

    Sequence numbers (``tseq`` for transitions, ``row seq`` for rows) grow forever; the slot is
    the sequence number modulo the ring size. Live transitions are ``[head, tail)``.
    """

    def __init__(
        self,
        capacity: int,
        *,
        obs_rows: int | None = None,
        link_window_rows: int | None = None,
        sensors: int = NUM_SENSORS,
        beams: int = NUM_BEAMS,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"capacity={capacity} must be >= 1")
        # Default: 10 % more rows than transitions, so episodes of 10+ steps never bind.
        rows = obs_rows if obs_rows is not None else capacity + max(2, capacity // 10)
        window = (
            link_window_rows
            if link_window_rows is not None
            else max(0, min(rows - capacity, rows - 2))
        )
        if rows < 2:
            raise ValueError(f"obs_rows={rows} must be >= 2")
        if not 0 <= window <= rows - 2:
            raise ValueError(
                f"link_window_rows={window} must be in 0..obs_rows-2={rows - 2} "
                f"(capacity={capacity}, obs_rows={rows})"
            )
        self.capacity = capacity
        self.obs_rows = rows
        self.link_window_rows = window
        self.sensors = sensors
        self.beams = beams
        # Largest piece inserted at once: a piece allocates at most 2 rows per transition, and
        # those rows must never recycle a row that the same piece links to (window + 2n <= rows).
        self.max_chunk = max(1, min(capacity, (rows - window) // 2))
        # np.zeros maps pages lazily: resident memory grows as the table fills.
        self.scans_mm = np.zeros((rows, sensors, beams), dtype=np.uint16)
        self.present = np.zeros((rows, sensors), dtype=np.bool_)
        self.row_last_ref = np.full(rows, -1, dtype=np.int64)
        self.obs_row = np.zeros(capacity, dtype=np.int32)
        self.next_row = np.zeros(capacity, dtype=np.int32)
        self.fields: dict[str, np.ndarray] = {
            name: np.full(capacity, OPTIONAL_FIELDS.get(name, 0), dtype=dt)
            for name, dt in TRANSITION_FIELDS
        }
        self.has_demos = False  # whether any demonstration was ever stored: samples carry demo
        # whether any privileged view was ever stored: samples carry can_robot
        self.has_privileged = False
        # whether any previous actions were ever stored: samples carry prev_action (snapshots
        # record it, since PREV_NONE is also a value a batch may carry)
        self.has_prev_action = False
        self.head = 0
        self.tail = 0
        self.rows_allocated = 0
        self.evicted_for_rows = 0
        # (sender, episode id) -> (next step expected, row seq of its observation)
        self._chains: dict[tuple[str, int], tuple[int, int]] = {}

    # ---- sizes ---------------------------------------------------------------------------
    @property
    def size(self) -> int:
        return self.tail - self.head

    @property
    def guaranteed_size(self) -> int:
        """The size the table reaches whatever the episode lengths (after enough inserts).

        A live transition's rows are at most ``link_window_rows`` older than its insertion and
        every transition allocates at most two rows.
        """
        return max(1, min(self.capacity, (self.obs_rows - self.link_window_rows - 1) // 2))

    @property
    def nbytes(self) -> int:
        arrays = [self.scans_mm, self.present, self.row_last_ref, self.obs_row, self.next_row]
        return sum(a.nbytes for a in arrays) + sum(a.nbytes for a in self.fields.values())

    # ---- insert --------------------------------------------------------------------------
    def insert(self, batch: Transitions, *, sender: str = "") -> None:
        """Append ``batch`` in order, evicting the oldest transitions as needed."""
        n = len(batch)
        for start in range(0, n, self.max_chunk):
            stop = min(n, start + self.max_chunk)
            part = batch if (start, stop) == (0, n) else batch.select(slice(start, stop))
            self._insert_chunk(part, sender)

    def _insert_chunk(self, t: Transitions, sender: str) -> None:
        n = len(t)
        obs_seq, linked = self._link(t, sender)
        # Rows in batch order: an unlinked transition takes (obs row, next row), a linked one
        # only its next row.
        per = 1 + (~linked).astype(np.int64)
        first = self.rows_allocated + np.cumsum(per) - per
        next_seq = first + per - 1
        unlinked = np.nonzero(~linked)[0]
        obs_seq[unlinked] = first[unlinked]
        in_batch = linked & (obs_seq < 0)  # linked to a predecessor inside this batch
        obs_seq[in_batch] = next_seq[-obs_seq[in_batch] - 1]
        m = int(per.sum())

        # Evict whoever still references a row we are about to recycle (FIFO up to it).
        lo = self.rows_allocated - self.obs_rows
        if lo + m > 0:
            recycled = np.arange(max(lo, 0), lo + m) % self.obs_rows
            newest_ref = int(self.row_last_ref[recycled].max(initial=-1))
            if newest_ref >= self.head:
                evicted = min(newest_ref + 1, self.tail) - self.head
                self.evicted_for_rows += evicted
                self.head += evicted
        tseq = self.tail + np.arange(n, dtype=np.int64)
        self.tail += n
        if self.tail - self.head > self.capacity:
            self.head = self.tail - self.capacity

        rows_next = (next_seq % self.obs_rows).astype(np.int32)
        rows_obs = (obs_seq % self.obs_rows).astype(np.int32)
        self.scans_mm[rows_next] = t.next_scans_mm
        self.present[rows_next] = t.next_present
        self.row_last_ref[rows_next] = tseq
        if unlinked.size:
            self.scans_mm[rows_obs[unlinked]] = t.scans_mm[unlinked]
            self.present[rows_obs[unlinked]] = t.present[unlinked]
            self.row_last_ref[rows_obs[unlinked]] = tseq[unlinked]
        # A row is the obs of at most one successor, so these rows are distinct, and a newer
        # tseq always exceeds the allocator's: plain assignment is the maximum.
        linked_idx = np.nonzero(linked)[0]
        self.row_last_ref[rows_obs[linked_idx]] = tseq[linked_idx]
        self.rows_allocated += m

        slots = tseq % self.capacity
        self.obs_row[slots] = rows_obs
        self.next_row[slots] = rows_next
        can, prev = t.can_robot, t.prev_action
        for name, _ in TRANSITION_FIELDS:
            if name == "demo":
                self.fields[name][slots] = t.demo_mask()
            elif name.startswith("can_robot_"):
                # a batch without the view: NaN, written in place (no array per insert)
                column = np.nan if can is None else can[:, 0 if name.endswith("x") else 1]
                self.fields[name][slots] = column
            elif name in ("prev_action", "next_prev_action"):
                # a batch without them: PREV_NONE, written in place (no array per insert)
                self.fields[name][slots] = (
                    PREV_NONE if prev is None else prev[:, 0 if name == "prev_action" else 1]
                )
            else:
                self.fields[name][slots] = getattr(t, name)
        if t.demo is not None and t.demo.any():
            self.has_demos = True
        if t.can_robot is not None:
            self.has_privileged = True
        if t.prev_action is not None:
            self.has_prev_action = True
        self._remember_chains(t, sender, next_seq)

    def _link(self, t: Transitions, sender: str) -> tuple[np.ndarray, np.ndarray]:
        """Which transitions reuse an existing observation row.

        Returns ``obs_seq`` (a row seq for links to stored rows, ``-(j+1)`` for a link to the
        next observation of transition ``j`` of this batch, unset otherwise) and ``linked``.
        """
        n = len(t)
        eid = t.episode_id.astype(np.uint64)
        step = t.episode_step.astype(np.int64)
        order = np.lexsort((step, eid))
        se, ss = eid[order], step[order]
        follows = (se[1:] == se[:-1]) & (ss[1:] == ss[:-1] + 1)
        pred = np.full(n, -1, dtype=np.int64)
        pred[order[1:][follows]] = order[:-1][follows]
        obs_seq = np.zeros(n, dtype=np.int64)
        linked = pred >= 0
        idx = np.nonzero(linked)[0]
        if idx.size:
            same = _rows_equal(t.scans_mm[idx], t.next_scans_mm[pred[idx]]) & (
                t.present[idx] == t.next_present[pred[idx]]
            ).all(axis=1)
            linked[idx] = same
            obs_seq[idx] = -pred[idx] - 1
        # Heads of episode runs in this batch: continue a stored chain when it is still valid.
        starts = order[np.concatenate(([True], ~follows))]
        oldest_linkable = self.rows_allocated - self.link_window_rows
        eids, steps = eid[starts].tolist(), step[starts].tolist()
        heads, rows = [], []
        for i, e, k in zip(starts.tolist(), eids, steps, strict=True):
            chain = self._chains.get((sender, e))
            if chain is not None and chain[0] == k and chain[1] >= oldest_linkable:
                heads.append(i)
                rows.append(chain[1])
        if heads:
            hi, rs = np.array(heads), np.array(rows, dtype=np.int64)
            slot = rs % self.obs_rows
            same = _rows_equal(self.scans_mm[slot], t.scans_mm[hi]) & (
                self.present[slot] == t.present[hi]
            ).all(axis=1)
            linked[hi[same]] = True
            obs_seq[hi[same]] = rs[same]
        return obs_seq, linked

    def _remember_chains(self, t: Transitions, sender: str, next_seq: np.ndarray) -> None:
        """Where each episode of this batch continues: after its last transition in the batch."""
        eid = t.episode_id[::-1]
        uniq, first_rev = np.unique(eid, return_index=True)
        last = len(t) - 1 - first_rev
        ended = (t.terminated | t.truncated)[last].tolist()
        steps = t.episode_step[last].tolist()
        seqs = next_seq[last].tolist()
        for e, done, k, q in zip(uniq.tolist(), ended, steps, seqs, strict=True):
            if done:
                self._chains.pop((sender, e), None)
            else:
                self._chains[(sender, e)] = (k + 1, q)
        if len(self._chains) > _MAX_CHAINS:
            oldest = self.rows_allocated - self.link_window_rows
            self._chains = {k: c for k, c in self._chains.items() if c[1] >= oldest}
            while len(self._chains) > _MAX_CHAINS:
                self._chains.pop(next(iter(self._chains)))

    def forget_chains(self, sender: str) -> None:
        """Drop the episode chains of ``sender`` (after a restart or lost messages)."""
        self._chains = {k: c for k, c in self._chains.items() if k[0] != sender}

    # ---- read ----------------------------------------------------------------------------
    def gather(self, offsets: np.ndarray) -> Transitions:
        """Transitions at ``offsets`` from the oldest (0 = oldest, size-1 = newest)."""
        offsets = np.asarray(offsets, dtype=np.int64)
        if offsets.size and (offsets.min() < 0 or offsets.max() >= self.size):
            raise IndexError(f"offsets outside 0..{self.size - 1}")
        slots = (self.head + offsets) % self.capacity
        o, nx = self.obs_row[slots], self.next_row[slots]
        return Transitions(
            scans_mm=self.scans_mm[o],
            present=self.present[o],
            next_scans_mm=self.scans_mm[nx],
            next_present=self.present[nx],
            **{
                name: self.fields[name][slots]
                for name, _ in TRANSITION_FIELDS
                if name not in OPTIONAL_FIELDS
            },
            demo=self.fields["demo"][slots] if self.has_demos else None,
            can_robot=(
                np.stack((self.fields["can_robot_x"][slots], self.fields["can_robot_y"][slots]), 1)
                if self.has_privileged
                else None
            ),
            prev_action=(
                np.stack(
                    (self.fields["prev_action"][slots], self.fields["next_prev_action"][slots]), 1
                )
                if self.has_prev_action
                else None
            ),
        )

    def all(self) -> Transitions:
        """Every stored transition, oldest first (tests and tools; copies)."""
        return self.gather(np.arange(self.size))


def _rows_equal(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise equality of two (n, S, B) uint16 arrays, compared as 8-byte words when possible."""
    n = a.shape[0]
    flat_a, flat_b = a.reshape(n, -1), b.reshape(n, -1)
    if flat_a.shape[1] % 4 == 0 and flat_a.flags.c_contiguous and flat_b.flags.c_contiguous:
        flat_a, flat_b = flat_a.view(np.uint64), flat_b.view(np.uint64)
    return np.asarray((flat_a == flat_b).all(axis=1))
