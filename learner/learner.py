"""The learner process: sample, update, publish weights, checkpoint, report (Sec. V).

One loop (:func:`run_learner`) reads top to bottom: take a prefetched minibatch from the
replay, apply one update (double DQN, Eq. 2; or DropPath refinement from a frozen teacher,
Eq. 3), move the slow target, every ``publish_period_updates`` broadcast the weights, every
``checkpoint_period_s`` write a checkpoint, about once a second publish stats (and TensorBoard
scalars). It stops at ``total_updates`` or on SIGTERM/SIGINT, writing a last checkpoint.

A prioritized replay (``replay.sampling = "prioritized"``) is seen in its replies: a minibatch
that carries insert indices and importance weights is trained with the weights, and its new
|TD| go back on ``replay/priorities`` every ``priority_period_updates`` updates
(:class:`_PriorityReturns`). A uniform replay's minibatches take the paper's path unchanged.

Weights on the wire (docs/actor-learner.md): ``models.weights.to_bytes`` (safetensors whose
metadata holds architecture, version, learner step) is put on ``weights`` with congestion
control DROP (a slow actor must not throttle the others) and the same bytes answer
``weights/latest`` (late joiners, and actors that missed a DROPped version). The version counts
publishes and only ever rises, across restarts too: the newest published bytes are also kept in
``<checkpoint_dir>/policy.safetensors``, whose version a restarted learner continues from, so
actors never ignore a resumed learner's weights as "older".
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any

from fusion.config import LearnerConfig, Settings
from fusion.fileio import atomic_write_bytes
from fusion.lifecycle import stop_on_signals
from fusion.spec import POLICY_FILE

__all__ = ["POLICY_FILE", "WeightsPublisher", "pick_device", "run_learner"]

log = logging.getLogger(__name__)


def pick_device(name: str) -> Any:
    """``auto``: CUDA when present, else CPU; otherwise the named torch device."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"learner.device={name!r} but CUDA is not available here")
    return torch.device(name)


class WeightsPublisher:
    """Puts weights on ``weights`` (DROP) and answers ``weights/latest`` with the newest bytes."""

    def __init__(self, session: Any, keys: Any, *, policy_file: Path | None = None) -> None:
        import zenoh

        self._key_latest = keys.weights_latest
        self._lock = threading.Lock()
        self._latest: bytes | None = None
        self._policy_file = policy_file
        self._publisher = session.declare_publisher(
            keys.weights, congestion_control=zenoh.CongestionControl.DROP
        )
        self._queryable = session.declare_queryable(keys.weights_latest, self._on_query)
        self.published = 0

    def _on_query(self, query: Any) -> None:
        with self._lock:
            data = self._latest
        if data is not None:
            query.reply(self._key_latest, data)
        query.drop()  # answer now; a held query makes the caller wait out its timeout

    def publish(self, data: bytes) -> None:
        with self._lock:
            self._latest = data
        self._publisher.put(data)
        self.published += 1
        if self._policy_file is not None:
            # every publish (a few per second): atomic, but not fsynced each time
            atomic_write_bytes(self._policy_file, data, durable=False)

    def close(self) -> None:
        self._queryable.undeclare()
        self._publisher.undeclare()


class _Meter:
    """Means of the update metrics and the update rate over one stats period."""

    def __init__(self) -> None:
        self.reset(time.monotonic())

    def reset(self, now: float) -> None:
        self.start_s = now
        self.updates = 0
        self.sums: dict[str, float] = {}
        self.sample_wait_s = 0.0

    def add(self, metrics: dict[str, float]) -> None:
        self.updates += 1
        for k, v in metrics.items():
            self.sums[k] = self.sums.get(k, 0.0) + v

    def take(self) -> dict[str, float | None]:
        now = time.monotonic()
        out: dict[str, float | None] = (
            {k: v / self.updates for k, v in self.sums.items()} if self.updates else {}
        )
        out["updates_per_s"] = self.updates / max(now - self.start_s, 1e-9)
        out["sample_wait_s"] = self.sample_wait_s
        self.reset(now)
        return out


class _PriorityReturns:
    """Collects the new |TD| of prioritized minibatches; one message every ``period`` updates.

    ``dqn_update`` writes each minibatch's |TD| into a slice of one buffer on the learner's
    device, so sending costs one copy to the host per ``period`` updates, not one per update.
    The sender is declared on the first prioritized minibatch: a uniform run declares nothing.
    """

    def __init__(self, session: Any, keys: Any, *, ident: str, period: int, device: Any) -> None:
        self._session, self._keys, self._ident = session, keys, ident
        self._period = period
        self._device = device
        self._sender: Any = None
        self._td: Any = None
        self._index: list[Any] = []
        self._filled = 0

    @property
    def sent_messages(self) -> int:
        return 0 if self._sender is None else int(self._sender.sent_messages)

    def slot(self, index: Any) -> Any:
        """Where the |TD| of the minibatch named by ``index`` (insert indices) goes."""
        import torch

        from replay.client import PrioritySender

        n = len(index)
        if self._sender is None:
            self._sender = PrioritySender(self._session, self._keys, sender=self._ident)
        if self._td is None or self._td.shape[0] < self._filled + n:
            grown = torch.empty(max(self._period * n, self._filled + n), device=self._device)
            if self._td is not None:
                grown[: self._filled] = self._td[: self._filled]
            self._td = grown
        out = self._td[self._filled : self._filled + n]
        self._index.append(index)
        self._filled += n
        return out

    def after_update(self, learner_step: int, total_updates: int) -> None:
        """Send once ``period`` minibatches are collected, with the learner's progress."""
        import numpy as np

        if len(self._index) < self._period:
            return
        td_abs = self._td[: self._filled].cpu().numpy()
        self._sender.send(np.concatenate(self._index), td_abs,
                          learner_step=learner_step, total_updates=total_updates)  # fmt: skip
        self._index.clear()
        self._filled = 0

    def close(self) -> None:
        if self._sender is not None:
            self._sender.close()


def _build_networks(cfg: LearnerConfig, device: Any) -> tuple[Any, Any, Any, Any]:
    """(online, target, optimizer, teacher or None) for the configured mode."""
    import torch

    from learner import rules
    from models import make_q_network
    from models import weights as model_weights

    torch.manual_seed(cfg.seed)
    online = make_q_network(cfg.architecture).to(device)
    teacher = None
    if cfg.mode == "refine":
        # Eq. 3: the student starts from the converged teacher theta* and regresses its Q-values.
        if not cfg.teacher:
            raise ValueError("learner.teacher: mode=refine needs a teacher weights file")
        teacher = model_weights.build(model_weights.load(cfg.teacher)).to(device).eval()
        for p in teacher.parameters():
            p.requires_grad_(False)
        try:
            online.load_state_dict(teacher.state_dict())
        except RuntimeError as exc:
            raise ValueError(
                f"learner.teacher {cfg.teacher} does not fit architecture "
                f"{cfg.architecture!r}: {exc}"
            ) from exc
    target = make_q_network(cfg.architecture).to(device)
    target.load_state_dict(online.state_dict())
    target.eval()
    online.train()
    return online, target, rules.make_optimizer(online, cfg.lr), teacher


def run_learner(
    settings: Settings, *, stop: threading.Event | None = None, ident: str = "learner"
) -> dict[str, Any]:
    """Train until ``learner.total_updates`` (or SIGTERM/SIGINT); returns the last stats record."""
    import torch

    from fusion.keys import Keys
    from fusion.session import open_session
    from fusion.stats import Announcer
    from learner import checkpoint as ckpt
    from learner import rules
    from models import DropPath, RayDropout
    from models import weights as model_weights
    from replay.client import Sampler, SampleTimeout

    cfg = settings.learner
    stop = stop or threading.Event()
    stop_on_signals(stop)
    device = pick_device(cfg.device)
    if device.type == "cpu":
        torch.set_num_threads(cfg.threads)
    online, target, optimizer, teacher = _build_networks(cfg, device)
    dqn_cfg = rules.DQNConfig.from_settings(cfg)
    droppath = DropPath(p=cfg.droppath_p).train()
    ray_dropout = RayDropout(p=cfg.ray_dropout_p).train()
    ckpt_dir = Path(cfg.checkpoint_dir) if cfg.checkpoint_dir else None
    learner_step, version, resumed_from = 0, 0, None
    # Wall-clock time of the newest checkpoint (a resumed one counts: its age is real).
    last_ckpt_s: float | None = None
    if ckpt_dir is not None and (found := ckpt.load_latest(ckpt_dir)) is not None:
        ckpt.restore(found, online=online, target=target, optimizer=optimizer,
                     architecture=cfg.architecture)  # fmt: skip
        learner_step = resumed_from = found.learner_step
        last_ckpt_s = found.created_s
        version = int(found.counters.get("weights_version", 0))
        log.info("resumed from %s at learner step %d", found.path, learner_step)
    if ckpt_dir is not None and (ckpt_dir / POLICY_FILE).is_file():
        try:  # versions only rise, even past what was published after the last checkpoint
            version = max(version, model_weights.load(ckpt_dir / POLICY_FILE).version)
        except ValueError as exc:
            log.warning("ignoring %s: %s", ckpt_dir / POLICY_FILE, exc)
    keys = Keys(settings.zenoh.run)
    writer = None
    if cfg.tensorboard_dir:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=cfg.tensorboard_dir)
    record: dict[str, Any] = {}
    with open_session(settings.zenoh) as session:
        announcer = Announcer(session, keys, role="learner", ident=ident)
        if ckpt_dir is not None:
            ckpt_dir.mkdir(parents=True, exist_ok=True)
        publisher = WeightsPublisher(
            session, keys, policy_file=ckpt_dir / POLICY_FILE if ckpt_dir else None
        )
        sampler = Sampler(session, keys, batch_size=cfg.batch_size,
                          batches_per_fetch=cfg.batches_per_fetch, prefetch=cfg.prefetch_fetches,
                          timeout_s=max(cfg.sample_timeout_s, 2.0))  # fmt: skip
        priorities = _PriorityReturns(
            session, keys, ident=ident, period=cfg.priority_period_updates, device=device
        )

        def publish_weights() -> None:
            nonlocal version
            version += 1
            publisher.publish(model_weights.to_bytes(
                online, architecture=cfg.architecture, version=version, learner_step=learner_step
            ))  # fmt: skip

        def save() -> None:
            nonlocal last_ckpt_s
            if ckpt_dir is None:
                return
            ckpt.save_checkpoint(
                ckpt_dir, learner_step=learner_step, architecture=cfg.architecture,
                online=online, target=target if teacher is None else teacher,
                optimizer=optimizer, counters={"weights_version": version},
                keep=cfg.checkpoint_keep,
            )  # fmt: skip
            last_ckpt_s = time.time()

        def stats(meter: _Meter) -> dict[str, Any]:
            m = meter.take()
            rec: dict[str, Any] = {f"learner/{k}": v for k, v in m.items()}
            rec.update({
                "learner/learner_steps": learner_step,
                "learner/total_updates": cfg.total_updates,
                "learner/weights_version": version,
                "learner/checkpoint_age_s": None if last_ckpt_s is None
                else time.time() - last_ckpt_s,
                "learner/resumed_from_step": resumed_from,
                "learner/mode": cfg.mode,
                "learner/architecture": cfg.architecture,
                "learner/device": str(device),
                "learner/priority_messages_sent": priorities.sent_messages,
                "learner/done": learner_step >= cfg.total_updates,
            })  # fmt: skip
            if writer is not None:
                for k, v in rec.items():
                    if isinstance(v, int | float) and not isinstance(v, bool):
                        writer.add_scalar(k, v, learner_step)
                writer.flush()
            return rec

        meter = _Meter()
        try:
            publish_weights()  # actors start from the learner's weights, not from nothing
            next_ckpt_s = time.monotonic() + cfg.checkpoint_period_s
            while learner_step < cfg.total_updates and not stop.is_set():
                # 1. A prefetched minibatch; waiting is not spinning (the queue blocks).
                t0 = time.monotonic()
                try:
                    sampled = sampler.sample(timeout_s=cfg.sample_timeout_s)
                except SampleTimeout:
                    sampled = None
                meter.sample_wait_s += time.monotonic() - t0
                if sampled is not None:
                    # gamma^k of n-step transitions (actor.n_step); Eq. 2's gamma for k = 1
                    batch = rules.Batch.from_transitions(sampled, device, gamma=cfg.gamma)
                    # 2. One update: Eq. 2 (double DQN) or Eq. 3 (refinement).
                    if rules.scheduled(cfg.lr_final, cfg.lr_warmup_updates):  # annealed, warm-up
                        rules.set_learning_rate(optimizer, rules.learning_rate(
                            learner_step, lr=cfg.lr, lr_final=cfg.lr_final,
                            total_updates=cfg.total_updates, warmup_updates=cfg.lr_warmup_updates,
                        ))  # fmt: skip
                    td_abs = None
                    if teacher is None:
                        if sampled.sample_index is not None:  # prioritized: |TD| goes back
                            td_abs = priorities.slot(sampled.sample_index)
                        metrics = rules.dqn_update(online, target, optimizer, batch, dqn_cfg,
                                                   td_abs_out=td_abs)  # fmt: skip
                        if cfg.target_update == "soft":
                            rules.soft_update(target, online, cfg.target_tau)
                        elif (learner_step + 1) % cfg.target_period_updates == 0:
                            rules.hard_update(target, online)
                    else:
                        metrics = rules.refine_update(
                            online, teacher, optimizer, batch, droppath=droppath,
                            ray_dropout=ray_dropout, huber_delta=cfg.huber_delta,
                        )  # fmt: skip
                    learner_step += 1
                    meter.add(metrics)
                    if td_abs is not None:
                        priorities.after_update(learner_step, cfg.total_updates)
                    # 3. Weights to the actors every N updates.
                    if learner_step % cfg.publish_period_updates == 0:
                        publish_weights()
                # 4. Checkpoint and stats on the clock.
                if time.monotonic() >= next_ckpt_s:
                    save()
                    next_ckpt_s = time.monotonic() + cfg.checkpoint_period_s
                if announcer.due(cfg.stats_period_s):
                    record = stats(meter)
                    announcer.publish(record)
            # Budget reached or asked to stop: last weights, last checkpoint, last record.
            publish_weights()
            save()
            record = stats(meter)
            announcer.publish(record)
        finally:
            sampler.close()
            priorities.close()
            publisher.close()
            announcer.close()
            if writer is not None:
                writer.close()
    return record
