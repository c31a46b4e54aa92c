"""The binary wire schema: one encode, one decode (docs/architecture.md, "Message rules").

A message is a fixed little-endian header followed by the arrays of a :class:`Transitions`
batch as raw bytes, always in the same order. The same layout carries experience from actors
(``KIND_EXPERIENCE``) and sampled batches from the replay (``KIND_SAMPLE``). Ranges are uint16
millimetres (a URG-04LX reads 20-5600 mm; 0 means no echo).

A sample reply of a prioritized replay sets the header flag :data:`FLAG_SAMPLE_INFO` and appends,
per transition, ``sample_index`` (u64: the transition's insert index in the replay) and
``sample_weight`` (f32: its importance-sampling weight). A uniform replay's replies are unchanged
(flags 0), so the flag changed no schema version; a decoder from before the flag rejects a
prioritized reply as ``bad_flags``. A message of either kind whose batch holds demonstrations
(the scripted controller's actions, for a large-margin loss) sets :data:`FLAG_DEMO` and appends
a u1 ``demo`` per transition, after the sample info. A message whose batch carries the
simulator's privileged view (the can's position in the robot's frame, for a training-only
auxiliary loss: never an input of the policy) sets :data:`FLAG_PRIVILEGED` and appends two f32
``can_robot`` per transition. A message whose batch carries the previous actions (for a network
that reads the action taken before a state, ``late-acc-prev``) sets :data:`FLAG_PREV_ACTION` and
appends two u1 ``prev_action`` per transition, last (after ``can_robot`` when both are present).
A message without either flag is unchanged byte for byte, so neither changed the schema version.

The learner answers with a ``KIND_PRIORITIES`` message (:func:`encode_priorities`,
:func:`decode_priorities`): the same header, then the learner's step and budget (the replay
anneals beta on them) and, per sampled transition, its insert index and new |TD|. The replay
acknowledges experience with a ``KIND_ACK`` message (:func:`encode_ack`, :func:`decode_ack`):
the header (``epoch`` the actor process's), then per acknowledged message its ``seq`` and what
became of it (``ACK_*``).

:func:`decode` validates everything (magic, schema version, kind, sizes, shapes, action range,
finite rewards, 0/1 flags, range limits, previous actions) before it returns, and raises
:class:`WireError` with a short machine-readable ``reason`` that services count rejects under.
Nothing here ever unpickles.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

from fusionrl.core.spec import NUM_ACTIONS, NUM_BEAMS, NUM_SENSORS, PREV_NONE

MAGIC = b"FUSN"
# 2: bootstrap_steps (n-step returns) after episode_step
# 3: the sender's epoch (u64, after seq): a random id per sender process, so the replay tells a
#    restart by a new epoch instead of by seq 0 (fusionrl/replay/sequence.py)
SCHEMA_VERSION = 3
# What an older build's message gets told, by version.
_OLD_VERSIONS = {
    1: "before n-step returns and the sender epoch",
    2: "before the sender epoch (u64 after seq)",
}
KIND_EXPERIENCE = 1
KIND_SAMPLE = 2
KINDS = (KIND_EXPERIENCE, KIND_SAMPLE)  # the kinds that carry a Transitions batch
KIND_PRIORITIES = 3  # learner -> replay: new |TD| of sampled transitions (replay/priorities)
KIND_ACK = 4  # replay -> actor: which experience messages it holds (replay/ack/<actor_id>)
# What an ack says of each acknowledged message (docs/replay.md, "Acknowledged inserts").
ACK_LOGGED = 1  # accepted and in the replay's log: survives a kill of the replay process
ACK_STORED = 2  # accepted, in memory only (no log, or its write failed): a crash loses it
ACK_HELD = 3  # a repeat of a message the replay already holds (a resend whose ack was lost)
ACK_REFUSED = 4  # will never be stored (older than the sequence window, or a suspect jump)
ACK_STATUSES = (ACK_LOGGED, ACK_STORED, ACK_HELD, ACK_REFUSED)
# Header flag of a KIND_SAMPLE message: sample_index and sample_weight follow the 12 fields.
FLAG_SAMPLE_INFO = 0x01
# Header flag of either kind: a u1 ``demo`` per transition follows (after the sample info, if
# any): 1 where the action was the scripted controller's (a demonstration,
# fusionrl/actors/guide.py). A message without it has no demonstrations, so the flag changed no
# schema version.
FLAG_DEMO = 0x02
# Header flag of either kind: two f32 ``can_robot`` per transition follow, last: the can's
# position in the robot's frame at s (metres, x ahead, y to the left; NaN: unknown), which only
# the simulator knows. The learner's auxiliary loss reads it (learner.aux_weight); the policy
# never sees it. A message without it has none, so the flag changed no schema version.
FLAG_PRIVILEGED = 0x04
# Header flag of either kind: two u1 ``prev_action`` per transition follow, last (after
# can_robot, if any): the action taken just before s in its episode and the one taken just before
# s' (for a k-step transition, its k-th step's action), 0..NUM_ACTIONS-1, or PREV_NONE
# (fusionrl/core/spec.py) for an episode's first state. A network that reads the previous action
# (late-acc-prev) needs it; a message without it has none, so the flag changed no schema version.
FLAG_PREV_ACTION = 0x08
# The largest |coordinate| of can_robot a message may carry (the arena is a few metres across).
MAX_CAN_ROBOT_M = 100.0
# The flags a Transitions message may set (FLAG_SAMPLE_INFO on sample replies only).
_KNOWN_FLAGS = FLAG_SAMPLE_INFO | FLAG_DEMO | FLAG_PRIVILEGED | FLAG_PREV_ACTION

MAX_RANGE_MM = 5600
MAX_SENDER_BYTES = 128
MAX_COUNT = 1 << 20
# Longest n of an n-step return (the steps between s and s'; bootstrap with gamma**k).
MAX_BOOTSTRAP_STEPS = 100

# magic, schema version, kind, flags, sensors, beams, count, seq, epoch, sender length
_HEADER = struct.Struct("<4sHBBHHIQQH")
HEADER_BYTES = _HEADER.size

# (name, dtype, per-transition shape as a function of (sensors, beams))
_FIELDS: tuple[tuple[str, np.dtype, str], ...] = (
    ("scans_mm", np.dtype("<u2"), "sb"),
    ("present", np.dtype("u1"), "s"),
    ("action", np.dtype("u1"), ""),
    ("reward", np.dtype("<f4"), ""),
    ("next_scans_mm", np.dtype("<u2"), "sb"),
    ("next_present", np.dtype("u1"), "s"),
    ("terminated", np.dtype("u1"), ""),
    ("truncated", np.dtype("u1"), ""),
    ("weights_version", np.dtype("<u4"), ""),
    ("episode_id", np.dtype("<u8"), ""),
    ("episode_step", np.dtype("<u2"), ""),
    ("bootstrap_steps", np.dtype("u1"), ""),
)
_BOOL_FIELDS = ("present", "next_present", "terminated", "truncated")
# After the fields when FLAG_SAMPLE_INFO is set (prioritized replay, Schaul et al. 2016).
_SAMPLE_INFO: tuple[tuple[str, np.dtype], ...] = (
    ("sample_index", np.dtype("<u8")),
    ("sample_weight", np.dtype("<f4")),
)
# A priorities message's body: learner step and budget, then (index, td_abs) per transition.
_PROGRESS = struct.Struct("<QQ")


class WireError(ValueError):
    """A message that failed validation. ``reason`` is a short counter name."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass
class Transitions:
    """A batch of N transitions (s, a, r, s') as arrays; the unit of experience and sampling.

    ``present`` masks are bool; scans are uint16 millimetres. ``terminated`` (the episode ended:
    do not bootstrap) and ``truncated`` (the time limit cut it: bootstrap) stay separate.
    ``reward`` is the discounted sum of the ``bootstrap_steps`` = k rewards between s and s'
    (k = 1: the plain one-step transition); the learner bootstraps with gamma**k.
    """

    scans_mm: np.ndarray  # (N, S, B) uint16
    present: np.ndarray  # (N, S) bool
    action: np.ndarray  # (N,) uint8
    reward: np.ndarray  # (N,) float32
    next_scans_mm: np.ndarray  # (N, S, B) uint16
    next_present: np.ndarray  # (N, S) bool
    terminated: np.ndarray  # (N,) bool
    truncated: np.ndarray  # (N,) bool
    weights_version: np.ndarray  # (N,) uint32
    episode_id: np.ndarray  # (N,) uint64
    episode_step: np.ndarray  # (N,) uint16
    bootstrap_steps: np.ndarray  # (N,) uint8, k >= 1: s' is k env steps after s
    # Prioritized replay only (None otherwise): the insert index that names the transition in
    # the replay, and its importance-sampling weight in (0, 1].
    sample_index: np.ndarray | None = None  # (N,) uint64
    sample_weight: np.ndarray | None = None  # (N,) float32
    # Where the action was the scripted controller's (N,) bool; None: no demonstrations.
    demo: np.ndarray | None = None
    # The can's position in the robot's frame at s (N, 2) float32, metres (x ahead, y to the
    # left; NaN rows: unknown); None: no privileged view (training-only, never a policy input).
    can_robot: np.ndarray | None = None
    # The previous actions (N, 2) uint8: column 0 the action taken just before s in its episode,
    # column 1 the one just before s' (the k-th step's action of a k-step transition), PREV_NONE
    # at an episode's first state; None: the batch carries none.
    prev_action: np.ndarray | None = None
    _len: int = field(init=False, repr=False, default=0)

    def __post_init__(self) -> None:
        self._len = int(self.action.shape[0])

    def __len__(self) -> int:
        return self._len

    @classmethod
    def empty(cls, n: int, *, sensors: int = NUM_SENSORS, beams: int = NUM_BEAMS) -> Transitions:
        arrays = {}
        for name, dtype, dims in _FIELDS:
            shape = (n, *_dims(dims, sensors, beams))
            out_dtype = np.bool_ if name in _BOOL_FIELDS else dtype.newbyteorder("=")
            arrays[name] = np.zeros(shape, dtype=out_dtype)
        arrays["bootstrap_steps"][:] = 1  # a one-step transition unless told otherwise
        return cls(**arrays)

    @classmethod
    def concat(cls, parts: list[Transitions]) -> Transitions:
        arrays = {name: np.concatenate([getattr(p, name) for p in parts]) for name in _ALL}
        for name, _ in _SAMPLE_INFO:
            got = [getattr(p, name) for p in parts]
            if all(a is not None for a in got):
                arrays[name] = np.concatenate(got)
        if any(p.demo is not None for p in parts):
            arrays["demo"] = np.concatenate([p.demo_mask() for p in parts])
        if any(p.can_robot is not None for p in parts):
            arrays["can_robot"] = np.concatenate([p.can_robot_or_nan() for p in parts])
        if any(p.prev_action is not None for p in parts):
            arrays["prev_action"] = np.concatenate([p.prev_action_or_none() for p in parts])
        return cls(**arrays)

    def demo_mask(self) -> np.ndarray:
        """``demo`` as a (N,) bool array, all False where the batch has none."""
        return np.zeros(len(self), dtype=bool) if self.demo is None else self.demo

    def can_robot_or_nan(self) -> np.ndarray:
        """``can_robot`` as a (N, 2) float32 array, NaN where the batch has none."""
        if self.can_robot is None:
            return np.full((len(self), 2), np.nan, dtype=np.float32)
        return self.can_robot

    def prev_action_or_none(self) -> np.ndarray:
        """``prev_action`` as a (N, 2) uint8 array, PREV_NONE where the batch has none."""
        if self.prev_action is None:
            return np.full((len(self), 2), PREV_NONE, dtype=np.uint8)
        return self.prev_action

    def select(self, index: np.ndarray | slice) -> Transitions:
        arrays = {name: getattr(self, name)[index] for name in _ALL}
        for name, _ in _SAMPLE_INFO:
            if (a := getattr(self, name)) is not None:
                arrays[name] = a[index]
        if self.demo is not None:
            arrays["demo"] = self.demo[index]
        if self.can_robot is not None:
            arrays["can_robot"] = self.can_robot[index]
        if self.prev_action is not None:
            arrays["prev_action"] = self.prev_action[index]
        return Transitions(**arrays)


_ALL = tuple(name for name, _, _ in _FIELDS)


@dataclass(frozen=True)
class Priorities:
    """New priorities for sampled transitions (learner -> replay, ``replay/priorities``).

    ``index`` names each transition as the sample reply did (its insert index); ``td_abs`` is
    its new |TD| (the replay turns it into (|TD| + eps)^alpha). ``learner_step`` of
    ``total_updates`` is the learner's progress, on which the replay anneals beta.
    """

    index: np.ndarray  # (N,) uint64
    td_abs: np.ndarray  # (N,) float32, finite and >= 0
    learner_step: int
    total_updates: int


@dataclass
class Acks:
    """The replay's answer to one actor process: for each experience ``seq`` of that process
    (the header's ``epoch``), its ``status`` (``ACK_LOGGED``, ``ACK_STORED``, ``ACK_HELD`` or
    ``ACK_REFUSED``)."""

    seq: np.ndarray  # (N,) uint64
    status: np.ndarray  # (N,) uint8


@dataclass(frozen=True)
class Header:
    kind: int
    sender: str
    seq: int
    count: int
    sensors: int
    beams: int
    # A random id the sender chose at process start (0: none, e.g. the replay's replies).
    epoch: int = 0


def field_names() -> tuple[str, ...]:
    return tuple(name for name, _, _ in _FIELDS)


def _dims(dims: str, sensors: int, beams: int) -> tuple[int, ...]:
    return tuple(sensors if d == "s" else beams for d in dims)


def scans_to_mm(scans_m: np.ndarray) -> np.ndarray:
    """Metres (float) -> uint16 millimetres, rounded, clipped to the sensor's range."""
    mm = np.rint(np.asarray(scans_m, dtype=np.float64) * 1000.0)
    return np.clip(mm, 0, MAX_RANGE_MM).astype(np.uint16)


def mm_to_scans(scans_mm: np.ndarray) -> np.ndarray:
    """uint16 millimetres -> float32 metres."""
    return np.asarray(scans_mm, dtype=np.float32) * np.float32(0.001)


def message_bytes(
    count: int,
    *,
    sender: str,
    sensors: int = NUM_SENSORS,
    beams: int = NUM_BEAMS,
    sample_info: bool = False,
    demo: bool = False,
    privileged: bool = False,
    prev_action: bool = False,
) -> int:
    per = sum(
        dt.itemsize * int(np.prod(_dims(d, sensors, beams), dtype=np.int64)) for _, dt, d in _FIELDS
    )
    if sample_info:
        per += sum(dt.itemsize for _, dt in _SAMPLE_INFO)
    if demo:
        per += 1
    if privileged:
        per += 8
    if prev_action:
        per += 2
    return HEADER_BYTES + len(sender.encode()) + per * count


def _sender_bytes(sender: str) -> bytes:
    sender_b = sender.encode("utf-8")
    if len(sender_b) > MAX_SENDER_BYTES:
        raise ValueError(f"sender id longer than {MAX_SENDER_BYTES} bytes: {sender!r}")
    return sender_b


def encode(batch: Transitions, *, kind: int, sender: str, seq: int, epoch: int = 0) -> bytes:
    """Serialise ``batch``; the inverse of :func:`decode`. ``epoch``: the sender process's
    random id (experience: :class:`fusionrl.replay.client.Inserter` picks one per process)."""
    if kind not in KINDS:
        raise ValueError(f"unknown message kind {kind}")
    sender_b = _sender_bytes(sender)
    n = len(batch)
    sensors, beams = (
        batch.scans_mm.shape[1:] if batch.scans_mm.ndim == 3 else (NUM_SENSORS, NUM_BEAMS)
    )
    info = [getattr(batch, name) is not None for name, _ in _SAMPLE_INFO]
    if any(info) and not (all(info) and kind == KIND_SAMPLE):
        raise ValueError("sample_index and sample_weight go together, on sample replies only")
    flags = (
        (FLAG_SAMPLE_INFO if all(info) else 0)
        | (FLAG_DEMO if batch.demo is not None else 0)
        | (FLAG_PRIVILEGED if batch.can_robot is not None else 0)
        | (FLAG_PREV_ACTION if batch.prev_action is not None else 0)
    )
    parts = [
        _HEADER.pack(
            MAGIC, SCHEMA_VERSION, kind, flags, sensors, beams, n, seq, epoch, len(sender_b)
        ),
        sender_b,
    ]
    columns = [(name, dtype, _dims(dims, sensors, beams)) for name, dtype, dims in _FIELDS]
    if flags & FLAG_SAMPLE_INFO:
        columns += [(name, dtype, ()) for name, dtype in _SAMPLE_INFO]
    if flags & FLAG_DEMO:
        columns.append(("demo", np.dtype("u1"), ()))
    if flags & FLAG_PRIVILEGED:
        columns.append(("can_robot", np.dtype("<f4"), (2,)))
    if flags & FLAG_PREV_ACTION:
        columns.append(("prev_action", np.dtype("u1"), (2,)))
    for name, dtype, dims_ in columns:
        arr = np.ascontiguousarray(getattr(batch, name), dtype=dtype)
        expected = (n, *dims_)
        if arr.shape != expected:
            raise ValueError(f"field {name} has shape {arr.shape}, expected {expected}")
        parts.append(arr.tobytes())
    return b"".join(parts)


def encode_priorities(p: Priorities, *, sender: str, seq: int) -> bytes:
    """Serialise ``p`` (kind ``KIND_PRIORITIES``, sensors and beams 0); the inverse of
    :func:`decode_priorities`."""
    sender_b = _sender_bytes(sender)
    index = np.ascontiguousarray(p.index, dtype="<u8")
    td_abs = np.ascontiguousarray(p.td_abs, dtype="<f4")
    n = index.shape[0]
    if index.shape != (n,) or td_abs.shape != (n,):
        raise ValueError(f"index {index.shape} and td_abs {td_abs.shape} must be (N,) alike")
    return b"".join(
        (
            _HEADER.pack(MAGIC, SCHEMA_VERSION, KIND_PRIORITIES, 0, 0, 0, n, seq, 0, len(sender_b)),
            sender_b,
            _PROGRESS.pack(p.learner_step, p.total_updates),
            index.tobytes(),
            td_abs.tobytes(),
        )
    )


def encode_ack(acks: Acks, *, sender: str, seq: int, epoch: int) -> bytes:
    """Serialise ``acks`` (kind ``KIND_ACK``, sensors and beams 0, ``epoch`` the acknowledged
    actor process's); the inverse of :func:`decode_ack`."""
    sender_b = _sender_bytes(sender)
    seqs = np.ascontiguousarray(acks.seq, dtype="<u8")
    status = np.ascontiguousarray(acks.status, dtype="u1")
    n = seqs.shape[0]
    if seqs.shape != (n,) or status.shape != (n,):
        raise ValueError(f"seq {seqs.shape} and status {status.shape} must be (N,) alike")
    return b"".join(
        (
            _HEADER.pack(MAGIC, SCHEMA_VERSION, KIND_ACK, 0, 0, 0, n, seq, epoch, len(sender_b)),
            sender_b,
            seqs.tobytes(),
            status.tobytes(),
        )
    )


def decode_ack(data: bytes | bytearray | memoryview) -> tuple[Header, Acks]:
    """Parse and validate a ``KIND_ACK`` message; :class:`WireError` names the reason
    (beyond the header's: ``bad_status``, a status outside ``ACK_STATUSES``)."""
    buf = memoryview(data).cast("B") if not isinstance(data, bytes) else data
    kind, flags, s, b, count, seq, epoch, sender, offset = _header(buf)
    if kind != KIND_ACK:
        raise WireError("bad_kind", f"message kind {kind}, expected {KIND_ACK}")
    if flags != 0:
        raise WireError("bad_flags", f"header flags {flags:#x}, expected 0")
    if (s, b) != (0, 0):
        raise WireError("bad_shape", f"{s} sensors x {b} beams, expected 0 x 0")
    _check_count(count)
    expected = offset + count * (8 + 1)
    if len(buf) != expected:
        raise WireError("bad_size", f"{len(buf)} bytes, header implies {expected}")
    seqs = np.frombuffer(buf, dtype="<u8", count=count, offset=offset)
    status = np.frombuffer(buf, dtype="u1", count=count, offset=offset + 8 * count)
    if not np.isin(status, ACK_STATUSES).all():
        raise WireError("bad_status", f"ack status outside {ACK_STATUSES}")
    return Header(kind, sender, seq, count, s, b, epoch), Acks(seqs, status)


def decode(
    data: bytes | bytearray | memoryview,
    *,
    expect_kind: int | None = None,
    sensors: int = NUM_SENSORS,
    beams: int = NUM_BEAMS,
) -> tuple[Header, Transitions]:
    """Parse and validate a message. Raises :class:`WireError` naming the reason."""
    buf = memoryview(data).cast("B") if not isinstance(data, bytes) else data
    kind, flags, s, b, count, seq, epoch, sender, offset = _header(buf)
    if kind not in KINDS or (expect_kind is not None and kind != expect_kind):
        raise WireError("bad_kind", f"message kind {kind}, expected {expect_kind or KINDS}")
    info_on_experience = flags & FLAG_SAMPLE_INFO and kind != KIND_SAMPLE
    if flags & ~_KNOWN_FLAGS or info_on_experience:
        raise WireError("bad_flags", f"header flags {flags:#x} on a message of kind {kind}")
    if (s, b) != (sensors, beams):
        raise WireError("bad_shape", f"{s} sensors x {b} beams, expected {sensors} x {beams}")
    _check_count(count)
    info, demo = bool(flags & FLAG_SAMPLE_INFO), bool(flags & FLAG_DEMO)
    privileged, prev_action = bool(flags & FLAG_PRIVILEGED), bool(flags & FLAG_PREV_ACTION)
    expected = message_bytes(
        count,
        sender=sender,
        sensors=s,
        beams=b,
        sample_info=info,
        demo=demo,
        privileged=privileged,
        prev_action=prev_action,
    )
    if len(buf) != expected:
        raise WireError("bad_size", f"{len(buf)} bytes, header implies {expected}")
    arrays: dict[str, np.ndarray] = {}
    columns = [(name, dtype, (count, *_dims(dims, s, b))) for name, dtype, dims in _FIELDS]
    if info:
        columns += [(name, dtype, (count,)) for name, dtype in _SAMPLE_INFO]
    if demo:
        columns.append(("demo", np.dtype("u1"), (count,)))
    if privileged:
        columns.append(("can_robot", np.dtype("<f4"), (count, 2)))
    if prev_action:
        columns.append(("prev_action", np.dtype("u1"), (count, 2)))
    for name, dtype, shape in columns:
        n_items = int(np.prod(shape))
        arr = np.frombuffer(buf, dtype=dtype, count=n_items, offset=offset).reshape(shape)
        offset += n_items * dtype.itemsize
        arrays[name] = arr
    _validate(arrays)
    for name in (*_BOOL_FIELDS, *(("demo",) if demo else ())):
        arrays[name] = arrays[name].view(np.bool_)
    return Header(kind, sender, seq, count, s, b, epoch), Transitions(**arrays)


def decode_priorities(data: bytes | bytearray | memoryview) -> tuple[Header, Priorities]:
    """Parse and validate a ``KIND_PRIORITIES`` message; :class:`WireError` names the reason.

    Reasons beyond the header's: ``bad_progress`` (a budget of 0 updates) and ``bad_priority``
    (a |TD| that is negative, NaN or infinite).
    """
    buf = memoryview(data).cast("B") if not isinstance(data, bytes) else data
    kind, flags, s, b, count, seq, epoch, sender, offset = _header(buf)
    if kind != KIND_PRIORITIES:
        raise WireError("bad_kind", f"message kind {kind}, expected {KIND_PRIORITIES}")
    if flags != 0:
        raise WireError("bad_flags", f"header flags {flags:#x}, expected 0")
    if (s, b) != (0, 0):
        raise WireError("bad_shape", f"{s} sensors x {b} beams, expected 0 x 0")
    _check_count(count)
    expected = offset + _PROGRESS.size + count * (8 + 4)
    if len(buf) != expected:
        raise WireError("bad_size", f"{len(buf)} bytes, header implies {expected}")
    learner_step, total_updates = _PROGRESS.unpack_from(buf, offset)
    offset += _PROGRESS.size
    if total_updates < 1:
        raise WireError("bad_progress", f"total_updates {total_updates} < 1")
    index = np.frombuffer(buf, dtype="<u8", count=count, offset=offset)
    td_abs = np.frombuffer(buf, dtype="<f4", count=count, offset=offset + 8 * count)
    if not np.isfinite(td_abs).all() or td_abs.min() < 0:
        raise WireError("bad_priority", "a |TD| is negative, NaN or infinite")
    header = Header(kind, sender, seq, count, s, b, epoch)
    return header, Priorities(index, td_abs, int(learner_step), int(total_updates))


def _header(buf: bytes | memoryview) -> tuple[int, int, int, int, int, int, int, str, int]:
    """The checks every kind shares;
    (kind, flags, sensors, beams, count, seq, epoch, sender, offset)."""
    if len(buf) >= 6 and bytes(buf[:4]) == MAGIC:  # the version first: older headers are shorter
        (version,) = struct.unpack_from("<H", buf, 4)
        if version != SCHEMA_VERSION:
            why = _OLD_VERSIONS.get(version, "unknown")
            raise WireError(
                "bad_version",
                f"schema version {version} ({why}), this build speaks {SCHEMA_VERSION}: "
                "run every actor, learner and replay from the same build",
            )
    if len(buf) < HEADER_BYTES:
        raise WireError(
            "truncated", f"{len(buf)} bytes is shorter than the {HEADER_BYTES}-byte header"
        )
    magic, version, kind, flags, s, b, count, seq, epoch, sender_len = _HEADER.unpack_from(buf, 0)
    if magic != MAGIC:
        raise WireError("bad_magic", f"magic {bytes(magic)!r} is not {MAGIC!r}")
    if sender_len > MAX_SENDER_BYTES:
        raise WireError("bad_sender", f"sender id of {sender_len} bytes")
    try:
        sender = bytes(buf[HEADER_BYTES : HEADER_BYTES + sender_len]).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise WireError("bad_sender", "sender id is not UTF-8") from exc
    if len(sender.encode()) != sender_len:
        raise WireError("bad_size", f"{len(buf)} bytes, cut inside the sender id")
    return kind, flags, s, b, count, seq, epoch, sender, HEADER_BYTES + sender_len


def _check_count(count: int) -> None:
    if count == 0 or count > MAX_COUNT:
        raise WireError("bad_count", f"count {count} outside 1..{MAX_COUNT}")


def _validate(a: dict[str, np.ndarray]) -> None:
    for name in (*_BOOL_FIELDS, *(("demo",) if "demo" in a else ())):
        if a[name].max(initial=0) > 1:
            raise WireError("bad_flag", f"{name} holds values other than 0 and 1")
    if a["action"].max(initial=0) >= NUM_ACTIONS:
        raise WireError(
            "bad_action", f"action {int(a['action'].max())} outside 0..{NUM_ACTIONS - 1}"
        )
    k = a["bootstrap_steps"]
    if k.size and (k.min() < 1 or k.max() > MAX_BOOTSTRAP_STEPS):
        raise WireError(
            "bad_bootstrap_steps",
            f"bootstrap_steps {int(k.min())}..{int(k.max())} outside 1..{MAX_BOOTSTRAP_STEPS}",
        )
    if not np.isfinite(a["reward"]).all():
        raise WireError("bad_reward", "reward is NaN or infinite")
    if (c := a.get("can_robot")) is not None and (np.abs(c[~np.isnan(c)]) > MAX_CAN_ROBOT_M).any():
        raise WireError(
            "bad_can_robot", f"can_robot holds a coordinate beyond {MAX_CAN_ROBOT_M} m (or inf)"
        )
    if (p := a.get("prev_action")) is not None and p.max(initial=0) > PREV_NONE:
        raise WireError(
            "bad_prev_action", f"prev_action {int(p.max())} outside 0..{PREV_NONE} (PREV_NONE)"
        )
    if (w := a.get("sample_weight")) is not None and not ((w > 0) & (w <= 1)).all():
        raise WireError("bad_weight", "an importance-sampling weight outside (0, 1]")
    for name in ("scans_mm", "next_scans_mm"):
        if a[name].max(initial=0) > MAX_RANGE_MM:
            raise WireError(
                "bad_range", f"{name} holds {int(a[name].max())} mm > {MAX_RANGE_MM} mm"
            )
