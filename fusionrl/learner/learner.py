"""The learner process: sample, update, publish weights, checkpoint, report (Sec. V).

The update itself is :class:`fusionrl.learner.step.Learner` (pure of transport).
:func:`learner_loop` reads top to bottom around it: take a minibatch from a
:class:`fusionrl.core.seams.BatchSource`, ``fusionrl.learner.step`` it, every
``publish_period_updates`` put the weights into a :class:`fusionrl.core.seams.WeightsSink`, every
``checkpoint_period_s`` write a checkpoint, about once a second a stats record. It stops at
``total_updates`` or when ``stop`` is set, writing a last checkpoint. :func:`run_learner` is the
shell: it opens the zenoh session and hands the loop the replay's ``BatchFetcher``, a
:class:`WeightsPublisher`, the ``PrioritySender``, the ``Announcer``.

A prioritized replay (``fusionrl.replay.sampling = "prioritized"``) is seen in its replies: a
minibatch that carries insert indices and importance weights is trained with the weights, and its
new |TD| go back on ``replay/priorities`` every ``priority_period_updates`` updates. A uniform
replay's minibatches take the paper's path unchanged.

Weights on the wire (docs/actor-learner.md): ``fusionrl.models.weights.to_bytes`` (safetensors whose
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
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fusionrl.core.config import Settings
from fusionrl.core.fileio import atomic_write_bytes
from fusionrl.core.lifecycle import stop_on_signals
from fusionrl.core.seams import BatchSource, StatsSink, WeightsSink
from fusionrl.core.spec import POLICY_FILE

if TYPE_CHECKING:
    from fusionrl.learner.checkpoint import Checkpoints
    from fusionrl.learner.step import Learner

__all__ = [
    "POLICY_FILE",
    "BatchWaits",
    "WeightsPublisher",
    "learner_loop",
    "pick_device",
    "run_learner",
]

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


class BatchWaits:
    """How long the learner waited for one minibatch: the time of every ``sample`` call since
    the last that returned a batch, summed (a wait of several timeouts is one wait). The wait
    for the first batch (the replay's warm-up) is not counted; ``longest_s`` is the longest
    since, the wait still open included."""

    def __init__(self) -> None:
        self._open_s = 0.0
        self._longest_s = 0.0
        self._started = False

    def add(self, seconds: float, *, got: bool) -> None:
        """One ``sample`` call that took ``seconds`` and returned a batch (``got``) or not."""
        self._open_s += seconds
        if got:
            if self._started:
                self._longest_s = max(self._longest_s, self._open_s)
            self._started = True
            self._open_s = 0.0

    @property
    def longest_s(self) -> float | None:
        """The longest wait for one minibatch since the first batch; None before it."""
        if not self._started:
            return None
        return max(self._longest_s, self._open_s)


class _LazyPrioritySender:
    """A ``PrioritySender`` declared on the first message: a uniform run declares nothing."""

    def __init__(self, session: Any, keys: Any, *, ident: str) -> None:
        self._session, self._keys, self._ident = session, keys, ident
        self._sender: Any = None

    @property
    def sent_messages(self) -> int:
        return 0 if self._sender is None else int(self._sender.sent_messages)

    def send(self, index: Any, td_abs: Any, *, learner_step: int, total_updates: int) -> None:
        from fusionrl.replay.client import PrioritySender

        if self._sender is None:
            self._sender = PrioritySender(self._session, self._keys, sender=self._ident)
        self._sender.send(index, td_abs, learner_step=learner_step, total_updates=total_updates)

    def close(self) -> None:
        if self._sender is not None:
            self._sender.close()


class _TensorBoard:
    """Stats records to the announcer and, with ``learner.tensorboard_dir``, as scalars; the
    run's provenance (``hparams``: :func:`fusionrl.core.provenance.hparams`) once, as TensorBoard
    hparams of the same run."""

    # the scalars the HParams dashboard shows beside each run's hparams
    METRICS = ("learner/loss", "learner/avg_max_q")

    def __init__(
        self,
        announcer: StatsSink,
        log_dir: str | None,
        *,
        hparams: dict[str, str | int | float | bool] | None = None,
    ) -> None:
        self._announcer = announcer
        self._writer: Any = None
        if log_dir:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(log_dir=log_dir)
            if hparams:
                self._write_hparams(hparams)

    def _write_hparams(self, values: dict[str, str | int | float | bool]) -> None:
        # summary.hparams into this run's own file: SummaryWriter.add_hparams would open a
        # second run in a subfolder, apart from the scalars
        from torch.utils.tensorboard.summary import hparams as hparams_summary

        metrics = dict.fromkeys(self.METRICS, 0.0)
        for summary in hparams_summary(values, metrics):
            self._writer.file_writer.add_summary(summary)
        self._writer.flush()

    def due(self, period_s: float) -> bool:
        return self._announcer.due(period_s)

    def publish(self, record: dict[str, Any]) -> None:
        self._announcer.publish(record)
        if self._writer is not None:
            step = record.get("learner/learner_steps", 0)
            for k, v in record.items():
                if isinstance(v, int | float) and not isinstance(v, bool):
                    self._writer.add_scalar(k, v, step)
            self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()


def learner_loop(
    learner: Learner,
    *,
    batches: BatchSource,
    weights: WeightsSink,
    stats_sink: StatsSink,
    stop: threading.Event,
    checkpoints: Checkpoints | None = None,
    extra_stats: Callable[[], dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Update until ``learner.total_updates`` or ``stop``; returns the last stats record.

    Weights go to ``weights`` at the start (actors start from the learner's weights, not from
    nothing), every ``publish_period_updates`` updates and at the end; ``extra_stats`` adds the
    transport's own counters to each record.
    """
    from fusionrl.learner.rules import Batch

    cfg = learner.cfg
    meter = _Meter()
    waits = BatchWaits()

    def record() -> dict[str, Any]:
        rec: dict[str, Any] = {f"learner/{k}": v for k, v in meter.take().items()}
        rec.update(
            {
                "learner/learner_steps": learner.learner_step,
                "learner/total_updates": cfg.total_updates,
                "learner/weights_version": learner.state.weights_version,
                "learner/checkpoint_age_s": None if checkpoints is None else checkpoints.age_s(),
                "learner/resumed_from_step": None
                if checkpoints is None
                else checkpoints.resumed_from,
                **{f"learner/{k}": v for k, v in learner.describe().items()},
                **(extra_stats() if extra_stats is not None else {}),
                "learner/longest_batch_wait_s": waits.longest_s,
                "learner/done": learner.done,
            }
        )
        return rec

    weights.publish(learner.next_weights())
    next_ckpt_s = time.monotonic() + cfg.checkpoint_period_s
    while not learner.done and not stop.is_set():
        # 1. A prefetched minibatch; waiting is not spinning (the source blocks).
        t0 = time.monotonic()
        try:
            sampled = batches.sample(timeout_s=cfg.sample_timeout_s)
        except TimeoutError:
            sampled = None
        waited = time.monotonic() - t0
        meter.sample_wait_s += waited
        waits.add(waited, got=sampled is not None)
        if sampled is not None:
            # 2. One update (gamma^k of n-step transitions; Eq. 2's gamma for k = 1).
            meter.add(
                learner.step(Batch.from_transitions(sampled, learner.device, gamma=cfg.gamma))
            )
            # 3. Weights to the actors every N updates.
            if learner.learner_step % cfg.publish_period_updates == 0:
                weights.publish(learner.next_weights())
        # 4. Checkpoint and stats on the clock.
        if checkpoints is not None and time.monotonic() >= next_ckpt_s:
            checkpoints.save(learner.state)
            next_ckpt_s = time.monotonic() + cfg.checkpoint_period_s
        if stats_sink.due(cfg.stats_period_s):
            stats_sink.publish(record())
    # Budget reached or asked to stop: last weights, last checkpoint, last record.
    weights.publish(learner.next_weights())
    if checkpoints is not None:
        checkpoints.save(learner.state)
    last = record()
    stats_sink.publish(last)
    return last


def check_supported(cfg: Any) -> None:
    """Refuse, at start, a setting the learner process does not carry out: DQfD's pre-training
    on scripted demonstrations (``learner.pretrain_updates``) runs in ``fusion probe`` only."""
    if cfg.pretrain_updates > 0:
        raise ValueError(
            f"learner.pretrain_updates={cfg.pretrain_updates}: the pre-training on scripted "
            "demonstrations runs in `fusion probe` only; set it to 0 for the learner process"
        )


def _pretrain_bearing(learner: Any, settings: Settings) -> None:
    """``learner.pretrain_bearing_updates`` before the first update, with its progress logged
    and its result in every stats record after (``learner/pretrained``)."""
    from fusionrl.learner.pretrain import pretrain_bearing, privileged_states

    cfg = settings.learner
    log.info("pre-training the trunk on the bearing: %d steps", cfg.pretrain_bearing_updates)
    got = pretrain_bearing(
        learner,
        privileged_states(
            cfg.pretrain_bearing_states, seed=cfg.seed + 70_000, arena=settings.arena
        ),
        updates=cfg.pretrain_bearing_updates,
        batch_size=cfg.pretrain_batch_size,
        lr=cfg.pretrain_bearing_lr,
        seed=cfg.seed,
        progress=lambda step, m: log.info(
            "pre-training %d/%d: loss %.4f, side %.3f",
            step,
            cfg.pretrain_bearing_updates,
            m["loss"],
            m["side_acc"],
        ),
    )
    learner.pretrained = {k: round(float(v), 4) for k, v in got.items()}
    log.info("pre-training done in %.0f s", got["seconds"])


def run_learner(
    settings: Settings, *, stop: threading.Event | None = None, ident: str = "learner"
) -> dict[str, Any]:
    """Train until ``learner.total_updates`` (or SIGTERM/SIGINT); returns the last stats record.

    The shell around :func:`learner_loop`: the learner (resumed from the newest checkpoint in
    ``learner.checkpoint_dir``), and the zenoh session with the loop's sources and sinks.
    """
    import torch

    from fusionrl.core.keys import Keys
    from fusionrl.core.provenance import hparams as provenance_hparams
    from fusionrl.core.session import open_session
    from fusionrl.core.stats import Announcer
    from fusionrl.learner.checkpoint import Checkpoints
    from fusionrl.learner.step import Learner
    from fusionrl.models import weights as model_weights
    from fusionrl.replay.client import BatchFetcher

    cfg = settings.learner
    check_supported(cfg)
    stop = stop or threading.Event()
    stop_on_signals(stop)
    device = pick_device(cfg.device)
    if device.type == "cpu":
        torch.set_num_threads(cfg.threads)
    keys = Keys(settings.zenoh.run)
    with open_session(settings.zenoh) as session:
        announcer = Announcer(session, keys, role="learner", ident=ident)
        priorities = _LazyPrioritySender(session, keys, ident=ident)
        learner = Learner(cfg, device=device, priorities=priorities)
        ckpt_dir = Path(cfg.checkpoint_dir) if cfg.checkpoint_dir else None
        checkpoints = None
        resumed = False
        if ckpt_dir is not None:
            checkpoints = Checkpoints(
                ckpt_dir, architecture=cfg.architecture, keep=cfg.checkpoint_keep
            )
            if (found := checkpoints.restore_latest(learner.state)) is not None:
                log.info("resumed from %s at learner step %d", found.path, found.learner_step)
                resumed = True
            if (ckpt_dir / POLICY_FILE).is_file():
                try:  # versions only rise, even past what was published after the checkpoint
                    learner.state.weights_version = max(
                        learner.state.weights_version,
                        model_weights.load(ckpt_dir / POLICY_FILE).version,
                    )
                except ValueError as exc:
                    log.warning("ignoring %s: %s", ckpt_dir / POLICY_FILE, exc)
            ckpt_dir.mkdir(parents=True, exist_ok=True)
        if cfg.pretrain_bearing_updates and not resumed:
            _pretrain_bearing(learner, settings)
        stats = _TensorBoard(
            announcer,
            cfg.tensorboard_dir,
            hparams=provenance_hparams(settings) if cfg.tensorboard_dir else None,
        )
        publisher = WeightsPublisher(
            session, keys, policy_file=ckpt_dir / POLICY_FILE if ckpt_dir else None
        )
        sampler = BatchFetcher(
            session,
            keys,
            batch_size=cfg.batch_size,
            batches_per_fetch=cfg.batches_per_fetch,
            prefetch=cfg.prefetch_fetches,
            timeout_s=max(cfg.sample_timeout_s, 2.0),
        )
        try:
            return learner_loop(
                learner,
                batches=sampler,
                weights=publisher,
                stats_sink=stats,
                stop=stop,
                checkpoints=checkpoints,
                extra_stats=lambda: {"learner/priority_messages_sent": priorities.sent_messages},
            )
        finally:
            sampler.close()
            priorities.close()
            publisher.close()
            stats.close()
            announcer.close()
