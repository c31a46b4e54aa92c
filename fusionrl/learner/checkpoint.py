"""Learner checkpoints: safetensors for every tensor, a JSON sidecar for the rest; never pickle.

A checkpoint is a folder ``ckpt-<learner_step, 12 digits>/`` holding

- ``tensors.safetensors``: ``online/<name>`` and ``target/<name>`` (the two networks),
  ``optimizer/<param index>/<state name>`` (torch's ``Optimizer.state_dict()``, whatever the
  optimiser keeps per parameter: this module knows no optimiser's layout),
  ``rng/torch`` and ``rng/cuda/<device>`` (generator states);
- ``meta.json``: format version, learner step, architecture, the learner's counters
  (weights version, ...), the optimiser's param groups (lr, alpha, eps, ...) and any
  non-tensor optimiser state.

It is written into a hidden temporary folder and renamed into place, and ``meta.json`` is
written last, so a learner killed mid-write leaves either the previous checkpoint or a stray
temporary folder (ignored), never a half checkpoint that looks whole. The newest ``keep``
checkpoints are kept.
"""

from __future__ import annotations

import json
import re
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from safetensors.torch import load_file, save_file

from fusionrl.core.fileio import fsync_path, replace_folder, temp_sibling

if TYPE_CHECKING:
    from fusionrl.learner.step import LearnerState

__all__ = [
    "CHECKPOINT_FORMAT",
    "Checkpoint",
    "CheckpointError",
    "Checkpoints",
    "latest_checkpoint",
    "list_checkpoints",
    "load_checkpoint",
    "load_latest",
    "restore",
    "save_checkpoint",
]

CHECKPOINT_FORMAT = 3
# Format 3: the learner's optimiser keeps its state per network parameter
# (fusionrl.learner.optimizer). Format 2 held the former FlatRMSprop's state (one flat tensor); the
# optimiser's own load_state_dict reads that layout, so format 2 still loads. Format 1 (late-acc /
# acc-dp's fc1 columns channel-major, and their optimiser statistics with them) is refused.
_READABLE_FORMATS = (2, 3)
_NAME = re.compile(r"^ckpt-(\d{12})$")
_TENSORS = "tensors.safetensors"
_META = "meta.json"


class CheckpointError(ValueError):
    """A checkpoint folder that cannot be read or does not fit the networks it is restored into."""


@dataclass
class Checkpoint:
    """What :func:`load_checkpoint` returns; :func:`restore` puts it back into live objects."""

    path: Path
    learner_step: int
    architecture: str
    counters: dict[str, Any]
    online: dict[str, torch.Tensor]
    target: dict[str, torch.Tensor]
    optimizer: dict[str, Any]  # torch's Optimizer.state_dict() form
    rng: dict[str, torch.Tensor] = field(default_factory=dict)
    created_s: float = 0.0


def _split_optimizer(state: dict[str, Any]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Optimizer.state_dict() -> (tensors for safetensors, JSON-able rest)."""
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for index, per_param in state["state"].items():
        for name, value in per_param.items():
            if isinstance(value, torch.Tensor):
                tensors[f"optimizer/{index}/{name}"] = value.detach().cpu().contiguous().clone()
            else:
                scalars.setdefault(str(index), {})[name] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def _join_optimizer(tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> dict[str, Any]:
    state: dict[int, dict[str, Any]] = {}
    for key, value in tensors.items():
        if key.startswith("optimizer/"):
            _, index, name = key.split("/", 2)
            state.setdefault(int(index), {})[name] = value
    for index, per_param in meta.get("scalars", {}).items():
        state.setdefault(int(index), {}).update(per_param)
    return {"state": state, "param_groups": meta["param_groups"]}


def save_checkpoint(
    directory: str | Path,
    *,
    learner_step: int,
    architecture: str,
    online: torch.nn.Module,
    target: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    counters: dict[str, Any] | None = None,
    keep: int = 3,
) -> Path:
    """Write a checkpoint atomically and prune all but the newest ``keep``; returns its folder."""
    if keep < 1:
        raise ValueError(f"keep must be >= 1, got {keep}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tensors: dict[str, torch.Tensor] = {}
    for prefix, net in (("online", online), ("target", target)):
        for name, value in net.state_dict().items():
            tensors[f"{prefix}/{name}"] = value.detach().cpu().contiguous().clone()
    optim_tensors, optim_meta = _split_optimizer(optimizer.state_dict())
    tensors.update(optim_tensors)
    tensors["rng/torch"] = torch.get_rng_state()
    if torch.cuda.is_available():
        for i, state in enumerate(torch.cuda.get_rng_state_all()):
            tensors[f"rng/cuda/{i}"] = state
    meta = {
        "format": CHECKPOINT_FORMAT,
        "learner_step": int(learner_step),
        "architecture": architecture,
        "counters": dict(counters or {}),
        "optimizer": optim_meta,
        "created_s": time.time(),
    }
    final = directory / f"ckpt-{int(learner_step):012d}"
    tmp = temp_sibling(final)
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    save_file(tensors, str(tmp / _TENSORS))
    fsync_path(tmp / _TENSORS)
    (tmp / _META).write_text(json.dumps(meta, indent=1))  # last: marks the folder complete
    fsync_path(tmp / _META)
    # the same step saved twice (e.g. SIGTERM right after a periodic save): the newer one wins
    replace_folder(tmp, final)
    for old in list_checkpoints(directory)[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def list_checkpoints(directory: str | Path) -> list[Path]:
    """Complete checkpoint folders (with ``meta.json``), oldest first."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    found = [p for p in directory.iterdir() if _NAME.match(p.name) and (p / _META).is_file()]
    return sorted(found, key=lambda p: int(_NAME.match(p.name).group(1)))  # type: ignore[union-attr]


def latest_checkpoint(directory: str | Path) -> Path | None:
    found = list_checkpoints(directory)
    return found[-1] if found else None


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Read one checkpoint folder onto the CPU. Raises :class:`CheckpointError` naming the file."""
    path = Path(path)
    try:
        meta = json.loads((path / _META).read_text())
        tensors = load_file(str(path / _TENSORS), device="cpu")
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path} cannot be read: {exc}") from exc
    except Exception as exc:  # safetensors raises its own error type on a corrupt file
        raise CheckpointError(f"checkpoint {path} cannot be read: {exc}") from exc
    fmt = meta.get("format")
    if fmt == 1:
        raise CheckpointError(
            f"checkpoint {path} has format 1 (fc1 columns channel-major, the optimiser's state "
            f"in the old flat layout), which this version no longer reads; readable formats: "
            f"{_READABLE_FORMATS}. Start from its weights file instead (format 1 weights load)"
        )
    if fmt not in _READABLE_FORMATS:
        raise CheckpointError(
            f"checkpoint {path} has format {fmt!r}, expected one of {_READABLE_FORMATS}"
        )

    def part(prefix: str) -> dict[str, torch.Tensor]:
        n = len(prefix) + 1
        return {k[n:]: v for k, v in tensors.items() if k.startswith(prefix + "/")}

    architecture = str(meta["architecture"])
    optimizer = _join_optimizer(tensors, meta["optimizer"])
    return Checkpoint(
        path=path,
        learner_step=int(meta["learner_step"]),
        architecture=architecture,
        counters=dict(meta.get("counters", {})),
        online=part("online"),
        target=part("target"),
        optimizer=optimizer,
        rng=part("rng"),
        created_s=float(meta.get("created_s", 0.0)),
    )


def load_latest(directory: str | Path) -> Checkpoint | None:
    """The newest readable checkpoint (falling back past unreadable ones), or None."""
    for path in reversed(list_checkpoints(directory)):
        try:
            return load_checkpoint(path)
        except CheckpointError:
            continue
    return None


def restore(
    ckpt: Checkpoint,
    *,
    online: torch.nn.Module,
    target: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    architecture: str | None = None,
    restore_rng: bool = True,
) -> None:
    """Load networks, optimiser and RNG state from ``ckpt`` into the live objects."""
    if architecture is not None and ckpt.architecture != architecture:
        raise CheckpointError(
            f"checkpoint {ckpt.path} holds architecture {ckpt.architecture!r}, "
            f"the learner is configured for {architecture!r}"
        )
    try:
        online.load_state_dict(ckpt.online)
        target.load_state_dict(ckpt.target)
        optimizer.load_state_dict(ckpt.optimizer)
    except (RuntimeError, KeyError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {ckpt.path} does not fit the networks: {exc}") from exc
    if restore_rng and "torch" in ckpt.rng:
        torch.set_rng_state(ckpt.rng["torch"])
        if torch.cuda.is_available():
            states = [ckpt.rng[k] for k in sorted(ckpt.rng) if k.startswith("cuda/")]
            if len(states) == torch.cuda.device_count():
                torch.cuda.set_rng_state_all(states)


class Checkpoints:
    """A learner's checkpoint folder: restores a :class:`fusionrl.learner.step.LearnerState` from
    the newest checkpoint and saves it, keeping the newest ``keep``."""

    def __init__(self, directory: str | Path, *, architecture: str, keep: int = 3) -> None:
        self.directory = Path(directory)
        self.architecture = architecture
        self.keep = keep
        self.resumed_from: int | None = None
        # wall-clock time of the newest checkpoint (a resumed one counts: its age is real)
        self.last_s: float | None = None

    def restore_latest(self, state: LearnerState) -> Checkpoint | None:
        """Put the newest readable checkpoint into ``state``; None (state untouched) if none."""
        found = load_latest(self.directory)
        if found is None:
            return None
        restore(
            found,
            online=state.online,
            target=state.target,
            optimizer=state.optimizer,
            architecture=self.architecture,
        )
        state.learner_step = self.resumed_from = found.learner_step
        state.weights_version = int(found.counters.get("weights_version", 0))
        self.last_s = found.created_s
        return found

    def save(self, state: LearnerState) -> Path:
        path = save_checkpoint(
            self.directory,
            learner_step=state.learner_step,
            architecture=self.architecture,
            online=state.online,
            target=state.target,
            optimizer=state.optimizer,
            counters={"weights_version": state.weights_version},
            keep=self.keep,
        )
        self.last_s = time.time()
        return path

    def age_s(self) -> float | None:
        return None if self.last_s is None else time.time() - self.last_s
