"""Weights files and messages: safetensors with metadata, never pickle (docs/architecture.md).

The same bytes travel on ``fusion/<run>/weights`` and sit in checkpoint files. The safetensors
header's ``__metadata__`` (string to string) carries::

    format          "fusionrl-weights"
    format_version  "2" (format 1 files still load; see :func:`upgrade_state_dict`)
    architecture    one of models.ALL_ARCHITECTURES (Table I's seven, or a variant)
    version         weights version (int, counts publications)
    learner_step    learner updates done when these weights were taken (int)
    parameter_count sum of tensor sizes, as in Table I
    action_rule     optional: the action rule the policy ships with, one of
                    fusionrl.core.action_rule.ACTION_RULES (greedy, no-undo, no-loop); absent in the
                    learner's files and every older file (None: fusion eval and the robot side
                    then act greedily). :func:`with_action_rule` stamps it on existing bytes
                    without touching the tensors

Loading validates the header, the architecture (against ``expect_architecture`` when given)
and every tensor's name and shape against the architecture, and raises :class:`WeightsError`
with a message naming what was expected and what was found.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import torch
from safetensors.torch import load as _st_load
from safetensors.torch import save as _st_save
from torch import nn

from fusionrl.core.action_rule import ACTION_RULES, check_rule
from fusionrl.core.fileio import atomic_write_bytes
from fusionrl.models.networks import ALL_ARCHITECTURES, FEATURE_LEN, QNetwork, make_q_network

FORMAT = "fusionrl-weights"
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
# Format 1 (until 2026-12-13): late-acc and acc-dp flattened their merged 32x32 map
# channel-major (fc1 column o*32 + l). Format 2: every network flattens position-major
# (l*32 + o), the channels-last memory order, which saves a copy per forward and backward.
_CHANNEL_MAJOR_IN_V1 = ("late-acc", "acc-dp")
MAX_HEADER_BYTES = 1 << 20  # our headers are ~2 kB; a bigger one is not ours
ACTION_RULE_KEY = "action_rule"  # the optional metadata field of the rule the policy ships with


class WeightsError(ValueError):
    """A weights file or message that is corrupt, foreign, or of another architecture."""


@dataclass
class LoadedWeights:
    """Decoded weights: the tensors and what the metadata says about them."""

    architecture: str
    version: int
    learner_step: int
    state_dict: dict[str, torch.Tensor]
    metadata: dict[str, str] = field(default_factory=dict)
    action_rule: str | None = None  # the recorded action rule; None: the file records none


@cache
def expected_shapes(architecture: str) -> dict[str, tuple[int, ...]]:
    net = make_q_network(architecture)
    return {k: tuple(v.shape) for k, v in net.state_dict().items()}


def fc1_columns_to_position_major(weight: torch.Tensor) -> torch.Tensor:
    """fc1 weight (256, 1024) with columns o*32 + l -> columns l*32 + o (same network)."""
    rows = weight.shape[0]
    side = FEATURE_LEN  # the merged map: 32 filters x 32 positions
    return weight.reshape(rows, side, side).transpose(1, 2).reshape(rows, side * side)


def fc1_layout_changed(architecture: str, format_version: int) -> bool:
    """Whether fc1's columns of ``architecture`` were ordered differently in that format."""
    return format_version < 2 and architecture in _CHANNEL_MAJOR_IN_V1


def upgrade_state_dict(
    architecture: str, state: dict[str, torch.Tensor], format_version: int
) -> dict[str, torch.Tensor]:
    """A state dict written under ``format_version`` in today's layout (a new dict if changed).

    Format 1 late-acc / acc-dp weights get fc1's columns reordered to position-major; the
    network computes the same Q-values (tested). Every other case is returned as it is.
    """
    if not fc1_layout_changed(architecture, format_version):
        return state
    upgraded = dict(state)
    upgraded["fc1.weight"] = fc1_columns_to_position_major(state["fc1.weight"]).contiguous()
    return upgraded


def _checked_rule(rule: str | None) -> str | None:
    """``rule`` (None: none) if it is one of ACTION_RULES, else a WeightsError naming the field."""
    if rule is None:
        return None
    try:
        return check_rule(rule)
    except ValueError as exc:
        raise WeightsError(f"weights metadata: {ACTION_RULE_KEY}: {exc}") from None


def to_bytes(
    net: nn.Module,
    *,
    architecture: str,
    version: int,
    learner_step: int,
    action_rule: str | None = None,
) -> bytes:
    """Serialise ``net``'s state dict as safetensors bytes with our metadata (``action_rule``:
    the rule the policy ships with, recorded when given)."""
    if architecture not in ALL_ARCHITECTURES:
        raise WeightsError(f"unknown architecture {architecture!r}; known: {ALL_ARCHITECTURES}")
    if isinstance(net, QNetwork) and net.architecture not in (architecture,):
        raise WeightsError(
            f"network is {net.architecture!r} but metadata would say {architecture!r}"
        )
    if version < 0 or learner_step < 0:
        raise WeightsError(f"version and learner_step must be >= 0, got {version}, {learner_step}")
    rule = _checked_rule(action_rule)
    # clone: parameters may share one flat storage (fusionrl.learner.rules flat optimiser), which
    # safetensors refuses; detached contiguous copies on the CPU are what travels.
    tensors = {k: v.detach().to("cpu").contiguous().clone() for k, v in net.state_dict().items()}
    metadata = {
        "format": FORMAT,
        "format_version": str(FORMAT_VERSION),
        "architecture": architecture,
        "version": str(int(version)),
        "learner_step": str(int(learner_step)),
        "parameter_count": str(sum(t.numel() for t in tensors.values())),
    }
    if rule is not None:
        metadata[ACTION_RULE_KEY] = rule
    return _st_save(tensors, metadata=metadata)


def _header_length(data: bytes, size: int) -> int:
    """The JSON header's length from the first 8 bytes of ``size`` bytes of weights."""
    if size < 8 or len(data) < 8:
        raise WeightsError(f"corrupt weights: {size} bytes is shorter than a header")
    (n,) = struct.unpack("<Q", data[:8])
    if n > MAX_HEADER_BYTES or 8 + n > size:
        raise WeightsError(f"corrupt weights: header length {n} does not fit {size} bytes")
    return int(n)


def _read_header(data: bytes, size: int | None = None) -> dict[str, object]:
    """The safetensors header (JSON) of weights whose first bytes are ``data`` (of ``size``
    bytes in all; default ``len(data)``), checked to be ours."""
    n = _header_length(data, len(data) if size is None else size)
    if 8 + n > len(data):
        raise WeightsError(f"corrupt weights: header length {n} does not fit {len(data)} bytes")
    try:
        header = json.loads(data[8 : 8 + n])
    except (ValueError, UnicodeDecodeError) as exc:
        raise WeightsError(f"corrupt weights: header is not JSON ({exc})") from exc
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise WeightsError(f"not fusionrl weights: expected format {FORMAT!r}, found {found!r}")
    assert isinstance(header, dict)
    return header


def _read_metadata(data: bytes) -> dict[str, str]:
    meta = _read_header(data)["__metadata__"]
    assert isinstance(meta, dict)
    return {str(k): str(v) for k, v in meta.items()}


def _rule_field(meta: dict[str, str]) -> str | None:
    """The recorded action rule: None when the metadata has none (every older file)."""
    if ACTION_RULE_KEY not in meta:
        return None
    value = meta[ACTION_RULE_KEY]
    if value not in ACTION_RULES:
        raise WeightsError(
            f"weights metadata: {ACTION_RULE_KEY} must be one of {', '.join(ACTION_RULES)}, "
            f"found {value!r}"
        )
    return value


def _int_field(meta: dict[str, str], name: str) -> int:
    try:
        value = int(meta[name])
    except (KeyError, ValueError) as exc:
        raise WeightsError(f"weights metadata: {name} missing or not an int") from exc
    if value < 0:
        raise WeightsError(f"weights metadata: {name} must be >= 0, found {value}")
    return value


def from_bytes(data: bytes, *, expect_architecture: str | None = None) -> LoadedWeights:
    """Decode and validate safetensors bytes made by :func:`to_bytes`."""
    meta = _read_metadata(bytes(data))
    fmt_version = _int_field(meta, "format_version")
    if fmt_version not in READABLE_VERSIONS:
        raise WeightsError(
            f"weights format_version: expected one of {READABLE_VERSIONS}, found {fmt_version}"
        )
    arch = meta.get("architecture", "")
    if arch not in ALL_ARCHITECTURES:
        raise WeightsError(
            f"weights architecture: expected one of {ALL_ARCHITECTURES}, found {arch!r}"
        )
    if expect_architecture is not None and arch != expect_architecture:
        raise WeightsError(
            f"weights architecture: expected {expect_architecture!r}, found {arch!r}"
        )
    try:
        state = _st_load(bytes(data))
    except Exception as exc:  # safetensors raises its own error types on bad bytes
        raise WeightsError(f"corrupt weights: {exc}") from exc
    expected = expected_shapes(arch)
    if set(state) != set(expected):
        missing = sorted(set(expected) - set(state))
        extra = sorted(set(state) - set(expected))
        raise WeightsError(f"weights of {arch!r}: missing tensors {missing}, unexpected {extra}")
    for name, shape in expected.items():
        t = state[name]
        if tuple(t.shape) != shape or t.dtype != torch.float32:
            raise WeightsError(
                f"weights of {arch!r}: {name} expected float32 {shape}, "
                f"found {t.dtype} {tuple(t.shape)}"
            )
        if not bool(torch.isfinite(t).all()):
            raise WeightsError(f"weights of {arch!r}: {name} holds NaN or inf")
    return LoadedWeights(
        architecture=arch,
        version=_int_field(meta, "version"),
        learner_step=_int_field(meta, "learner_step"),
        state_dict=upgrade_state_dict(arch, state, fmt_version),
        metadata=meta,
        action_rule=_rule_field(meta),
    )


def with_action_rule(data: bytes, rule: str | None) -> bytes:
    """The same weights with ``action_rule`` set to ``rule`` (None: removed) in the metadata;
    the tensors' bytes and every other field are kept as they are. ``data`` must be valid
    weights (:func:`from_bytes`), and so is the result."""
    data = bytes(data)
    from_bytes(data)  # refuse what is not valid weights before rewriting it
    checked = _checked_rule(rule)
    header = _read_header(data)
    body = data[8 + _header_length(data, len(data)) :]
    meta = dict(header["__metadata__"])  # type: ignore[call-overload]
    if meta.get(ACTION_RULE_KEY) == checked:
        return data  # already so: the same bytes
    meta.pop(ACTION_RULE_KEY, None)
    if checked is not None:
        meta[ACTION_RULE_KEY] = checked
    header["__metadata__"] = meta
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)  # safetensors pads its header to 8 bytes with spaces
    out = struct.pack("<Q", len(text)) + text + body
    from_bytes(out)  # the rewritten header still describes the same tensors
    return out


def read_action_rule(path: str | Path) -> str | None:
    """The action rule a weights file records (None: none), from its header alone;
    :class:`WeightsError` names the file when it is not our weights or the field is bad."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            size = path.stat().st_size
            head = f.read(8)
            n = _header_length(head, size)
            header = _read_header(head + f.read(n), size)
    except OSError as exc:
        raise WeightsError(f"cannot read weights file {path}: {exc.strerror or exc}") from exc
    except WeightsError as exc:
        raise WeightsError(f"{path}: {exc}") from exc
    meta = header["__metadata__"]
    assert isinstance(meta, dict)
    try:
        return _rule_field({str(k): str(v) for k, v in meta.items()})
    except WeightsError as exc:
        raise WeightsError(f"{path}: {exc}") from exc


def save(
    path: str | Path,
    net: nn.Module,
    *,
    architecture: str,
    version: int,
    learner_step: int,
    action_rule: str | None = None,
) -> Path:
    """Write weights atomically (a temporary file in the same folder, then rename)."""
    data = to_bytes(
        net,
        architecture=architecture,
        version=version,
        learner_step=learner_step,
        action_rule=action_rule,
    )
    return atomic_write_bytes(path, data)


def _read_file(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise WeightsError(f"cannot read weights file {path}: {exc.strerror or exc}") from exc


def stamp_action_rule(path: str | Path, rule: str | None) -> Path:
    """Rewrite a weights file atomically with ``action_rule`` = ``rule`` (None: removed),
    its tensors untouched (:func:`with_action_rule`); WeightsError names the file."""
    path = Path(path)
    data = _read_file(path)
    try:
        stamped = with_action_rule(data, rule)
    except WeightsError as exc:
        raise WeightsError(f"{path}: {exc}") from exc
    return path if stamped == data else atomic_write_bytes(path, stamped)


def load(path: str | Path, *, expect_architecture: str | None = None) -> LoadedWeights:
    """Read and validate a weights file; :class:`WeightsError` names the file on failure."""
    path = Path(path)
    data = _read_file(path)
    try:
        return from_bytes(data, expect_architecture=expect_architecture)
    except WeightsError as exc:
        raise WeightsError(f"{path}: {exc}") from exc


def build(loaded: LoadedWeights) -> QNetwork:
    """The network of ``loaded.architecture`` with these weights, in eval mode."""
    net = make_q_network(loaded.architecture)
    net.load_state_dict(loaded.state_dict, strict=True)
    return net.eval()
