"""The seven Q-networks of Table I behind one registry, :func:`make_q_network`.

Every network is called as ``net(scans, present)``: ``scans`` (B, 3, 128) float32 metres (sensor
0 is the robot's own lidar, 1 and 2 the corner lidars), ``present`` (B, 3) bool; it returns
(B, 7) Q-values, one per action of the arena (Sec. III). A network whose ``takes_prev_action``
is set (the variant *late-acc-prev*, not one of Table I's) is called as
``net(scans, present, prev_action)`` with (B,) int64 previous actions (0..6, or
:data:`PREV_NONE` at an episode's first state), which its fc1 reads one-hot.

The layer shapes are pinned by the parameter counts of Table I (Sec. IV): 1-D convolutions of
kernel width 5 over the 128 beams, stride 2 and padding 2 twice (128 -> 64 -> 32), 16 then 32
filters per sensor (48 and 96 in *Early (large)*), fc(256), fc(7), ReLU everywhere. In the late
models each sensor has its own two convolutions; they run as ONE grouped convolution
(``groups=3``), which has exactly the parameters of three separate ones and is much faster on
a CPU. The second convolution's ReLU comes after the merge (Sec. IV-B).

Missing sensors: *Late (acc)* and *Acc + DP* leave an absent sensor's path out of the sum (the
mask multiplies the path, which is what DropPath trains for); every other model sees an
absent sensor's scan as zeros, as the paper's robot did. ``docs/models.md`` adds the counts up.

Every network is trained through ONE declared gradient path, :class:`PairPath`'s
``pair_forward`` / ``pair_backward`` (what ``fusionrl.learner.rules.dqn_update`` calls): autograd
over ``forward`` by default; *Late (acc)* and *Acc + DP* override it with a fused hand-written pass
(:mod:`fusionrl.models.late_acc`) that falls back to the default when a subclass changes the
network.

Every network flattens its last feature map position-major (index l*C + c, the channels-last
memory order), and fc1's weight columns follow that order.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from fusionrl.core.spec import (
    ALL_ARCHITECTURES,
    NUM_ACTIONS,
    NUM_BEAMS,
    NUM_SENSORS,
    PREV_ACTIONS,
    PREV_NONE,
)
from fusionrl.core.spec import ARCHITECTURES as ARCHITECTURES  # re-exported: Table I's seven
from fusionrl.models import late_acc
from fusionrl.models.layout import flat, planes

KERNEL = 5
STRIDE = 2
PADDING = 2
FEATURE_LEN = 32  # 128 -> 64 -> 32 after two stride-2 convolutions
HIDDEN = 256


# Table I of the paper: the number of parameters of each model.
PARAMETER_COUNTS: dict[str, int] = {
    "single": 266_887,
    "early-small": 267_047,
    "early-large": 812_391,
    "late-concat": 796_551,
    "late-conv": 275_367,
    "late-acc": 272_263,
    "acc-dp": 272_263,
}
# Beside Table I: late-acc and single with fc1 reading the one-hot previous action too (8 x 256
# more each).
VARIANT_PARAMETER_COUNTS: dict[str, int] = {
    "late-acc-prev": 272_263 + PREV_ACTIONS * 256,
    "single-prev": 266_887 + PREV_ACTIONS * 256,
}


def _conv(in_ch: int, out_ch: int, groups: int = 1) -> nn.Conv1d:
    return nn.Conv1d(in_ch, out_ch, KERNEL, stride=STRIDE, padding=PADDING, groups=groups)


def _bias(conv: nn.Conv1d) -> torch.Tensor:
    """A convolution's bias (every convolution here has one)."""
    if conv.bias is None:
        raise ValueError("the Table I convolutions all have biases")
    return conv.bias


def _run(conv: nn.Conv1d, x: torch.Tensor) -> torch.Tensor:
    """Apply a Conv1d's parameters as a 2-D convolution on channels-last (B, C, 1, L) input.

    The input comes from :func:`fusionrl.models.layout.planes`.

    Measured here (2 threads, ``docs/models.md``): oneDNN's 1-D / NCHW path is 25% slower at
    batch 32 and, for the grouped convolutions, 4-5x slower at batch 256 than the same
    convolution as (1, 5) kernels on channels-last tensors. The parameters keep the Conv1d
    layout (out, in, 5), so weights files and the state dict do not depend on this.
    """
    return F.conv2d(
        x,
        conv.weight.unsqueeze(2),
        conv.bias,
        stride=(1, STRIDE),
        padding=(0, PADDING),
        groups=conv.groups,
    )


class PairPath(nn.Module):
    """The gradient path of a double-DQN step: Q(s) with a tape for its gradient, Q(s') without.

    ``pair_forward(s, present, s', present') -> (q, q_next, tape)`` (and, for a network that
    takes the previous action, ``prev_action`` and ``next_prev_action``): Q(s) and Q(s'), both
    (B, 7) and without autograd history, and the tape that ``pair_backward(tape, grad_q)``
    needs to accumulate dLoss/dparameters into each parameter's ``.grad`` (as ``backward()``
    would) from ``grad_q`` = dLoss/dQ(s). This default runs ``self(s, present)`` under
    autograd (the tape is its graph) and ``self(s', present')`` under ``no_grad``; a subclass
    may override the pair with a faster pass that gives the same values and gradients.
    """

    def pair_forward(
        self,
        scans: torch.Tensor,
        present: torch.Tensor,
        next_scans: torch.Tensor,
        next_present: torch.Tensor,
        prev_action: torch.Tensor | None = None,
        next_prev_action: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, Any]:
        s_prev, next_prev = (() if p is None else (p,) for p in (prev_action, next_prev_action))
        with torch.enable_grad():
            q = self(scans, present, *s_prev)
        with torch.no_grad():
            q_next = self(next_scans, next_present, *next_prev)
        return q.detach(), q_next, q

    def pair_backward(
        self, tape: Any, grad_q: torch.Tensor, grad_fc1: torch.Tensor | None = None
    ) -> None:
        """``grad_fc1``, if given, is a further dLoss/d(fc1's output after its ReLU) of the
        tape's B rows (a loss on the features, :class:`fusionrl.learner.rules.AuxLoss`), whose
        gradient joins Q's in the same backward pass; only a tape with those features takes it
        (:meth:`pair_fc1`)."""
        if isinstance(tape, FeatureTape):
            if grad_fc1 is None:
                tape.q.backward(grad_q)
            else:
                torch.autograd.backward((tape.q, tape.fc1), (grad_q, grad_fc1))
            return
        if not isinstance(tape, torch.Tensor):
            raise TypeError(
                f"{type(self).__name__}.pair_backward: the tape comes from another pass "
                f"({type(tape).__name__})"
            )
        if grad_fc1 is not None:
            raise TypeError(f"{type(self).__name__}.pair_backward: this tape has no fc1 output")
        tape.backward(grad_q)

    def pair_fc1(self, tape: Any) -> torch.Tensor | None:
        """fc1's output after its ReLU for the tape's B rows (no autograd history), or None
        where the pass that made the tape does not keep it."""
        if isinstance(tape, FeatureTape):
            return tape.fc1.detach()
        return None


class FeatureTape(NamedTuple):
    """The autograd tape of :meth:`QNetwork.pair_forward`: Q(s) and fc1's output on the way."""

    q: torch.Tensor  # (B, 7) with its graph
    fc1: torch.Tensor  # (B, 256) after the ReLU, in the same graph


class QNetwork(PairPath):
    """Base of the seven: checks the inputs and owns the fc(256) > fc(7) head."""

    architecture: str = ""
    # Whether fc1 also reads the one-hot previous action (a variant's, not Table I's).
    takes_prev_action: bool = False

    def __init__(self, features: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(features, HIDDEN)
        self.fc2 = nn.Linear(HIDDEN, NUM_ACTIONS)

    def head(self, features: torch.Tensor) -> torch.Tensor:
        """(B, F) features, already through their ReLU -> (B, 7) Q-values."""
        # F.linear, not self.fc1(...): the module call's hook machinery costs more than
        # these small layers' arithmetic on a CPU learner
        z = F.linear(features, self.fc1.weight, self.fc1.bias).relu_()
        return F.linear(z, self.fc2.weight, self.fc2.bias)

    def features(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def fc1_input(
        self, scans: torch.Tensor, present: torch.Tensor, prev_action: torch.Tensor | None = None
    ) -> torch.Tensor:
        """What fc1 reads: the fused features (after their ReLU), and for a network that takes
        it, the one-hot previous action after them. Inputs are not checked here."""
        return self.features(scans, present)

    def pair_forward(
        self,
        scans: torch.Tensor,
        present: torch.Tensor,
        next_scans: torch.Tensor,
        next_present: torch.Tensor,
        prev_action: torch.Tensor | None = None,
        next_prev_action: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, Any]:
        """:meth:`PairPath.pair_forward` whose tape keeps fc1's output too (a
        :class:`FeatureTape`), so a loss on the features shares this pass. A subclass that
        changes the head or the forward gets the plain pass of its own ``forward``."""
        cls = type(self)
        if cls.head is not QNetwork.head or cls.forward is not QNetwork.forward:
            return super().pair_forward(
                scans, present, next_scans, next_present, prev_action, next_prev_action
            )
        self.check_inputs(scans, present, prev_action)
        with torch.enable_grad():
            f = self.fc1_input(scans, present, prev_action)
            z = F.linear(f, self.fc1.weight, self.fc1.bias).relu()
            q = F.linear(z, self.fc2.weight, self.fc2.bias)
        with torch.no_grad():
            if next_prev_action is None:
                q_next = self(next_scans, next_present)
            else:
                q_next = self(next_scans, next_present, next_prev_action)
        return q.detach(), q_next, FeatureTape(q, z)

    def check_inputs(
        self, scans: torch.Tensor, present: torch.Tensor, prev_action: torch.Tensor | None = None
    ) -> None:
        """Raise ValueError naming the network unless scans is (B, 3, 128), present (B, 3) and
        ``prev_action`` (B,) integers where the network takes it, None where it does not."""
        if scans.dim() != 3 or scans.shape[1:] != (NUM_SENSORS, NUM_BEAMS):
            raise ValueError(
                f"{self.architecture}: scans must be (B, {NUM_SENSORS}, {NUM_BEAMS}), "
                f"got {tuple(scans.shape)}"
            )
        if present.shape != (scans.shape[0], NUM_SENSORS):
            raise ValueError(
                f"{self.architecture}: present must be ({scans.shape[0]}, {NUM_SENSORS}), "
                f"got {tuple(present.shape)}"
            )
        if not self.takes_prev_action:
            if prev_action is not None:
                raise ValueError(f"{self.architecture}: takes no previous action")
            return
        if prev_action is None:
            raise ValueError(f"{self.architecture}: needs the previous action (B,) as an input")
        if prev_action.shape != (scans.shape[0],) or prev_action.is_floating_point():
            raise ValueError(
                f"{self.architecture}: prev_action must be ({scans.shape[0]},) integers "
                f"0..{PREV_NONE} ({PREV_NONE}: none), got {tuple(prev_action.shape)} "
                f"{prev_action.dtype}"
            )

    def forward(
        self, scans: torch.Tensor, present: torch.Tensor, prev_action: torch.Tensor | None = None
    ) -> torch.Tensor:
        self.check_inputs(scans, present, prev_action)
        return self.head(self.fc1_input(scans, present, prev_action))


def _zero_absent(scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
    """An absent sensor reads zeros (the paper's robot saw a missing scan that way)."""
    return scans * present.to(scans.dtype).unsqueeze(-1)


class Single(QNetwork):
    """*Single*: only the robot's lidar. conv(16) > conv(32) > fc(256) > fc(7)."""

    architecture = "single"

    def __init__(self) -> None:
        super().__init__(32 * FEATURE_LEN)
        self.conv1 = _conv(1, 16)
        self.conv2 = _conv(16, 32)

    def features(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        x = planes(_zero_absent(scans[:, :1], present[:, :1]))
        return flat(F.relu(_run(self.conv2, F.relu(_run(self.conv1, x)))))


class Early(QNetwork):
    """*Early*: the three scans as three input planes of the first convolution (Sec. IV-A)."""

    def __init__(self, filters1: int, filters2: int) -> None:
        super().__init__(filters2 * FEATURE_LEN)
        self.conv1 = _conv(NUM_SENSORS, filters1)
        self.conv2 = _conv(filters1, filters2)

    def features(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        x = planes(_zero_absent(scans, present))
        return flat(F.relu(_run(self.conv2, F.relu(_run(self.conv1, x)))))


class EarlySmall(Early):
    """*Early (small)*: conv(16) > conv(32) > fc(256) > fc(7), 3 input planes."""

    architecture = "early-small"

    def __init__(self) -> None:
        super().__init__(16, 32)


class EarlyLarge(Early):
    """*Early (large)*: three times the filters, conv(48) > conv(96) > fc(256) > fc(7)."""

    architecture = "early-large"

    def __init__(self) -> None:
        super().__init__(48, 96)


class Late(QNetwork):
    """Late fusion: two convolutions per sensor (one grouped conv each), then a merge."""

    def __init__(self, features: int) -> None:
        super().__init__(features)
        # groups=3: sensor s has its own conv(16) > conv(32), in channels [16s, 16s+16) and
        # [32s, 32s+32): the parameters of three separate stacks, in one kernel call.
        self.conv1 = _conv(NUM_SENSORS, 16 * NUM_SENSORS, groups=NUM_SENSORS)
        self.conv2 = _conv(16 * NUM_SENSORS, 32 * NUM_SENSORS, groups=NUM_SENSORS)

    def paths(self, scans: torch.Tensor) -> torch.Tensor:
        """(B, 3, 128) -> (B, 96, 1, 32) channels-last: each sensor's 2nd conv before its ReLU.

        Channels [32s, 32s+32) belong to sensor s.
        """
        return _run(self.conv2, F.relu(_run(self.conv1, planes(scans))))


class LateConcat(Late):
    """*Late (concat)*: concatenate the three 32x32 maps, ReLU, fc(256) on 3072 inputs."""

    architecture = "late-concat"

    def __init__(self) -> None:
        super().__init__(NUM_SENSORS * 32 * FEATURE_LEN)

    def features(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        return flat(F.relu(self.paths(_zero_absent(scans, present))))


class LateConv(Late):
    """*Late (conv)*: concat, a width-1 conv(32) collapses the 96 planes, then the ReLU.

    The merge is concat + 1x1 conv, and the second convolution's ReLU follows the merge
    (Sec. IV-B), so the 1x1 conv mixes the sensors' pre-activations (a learned version of the
    plain sum of *Late (acc)*).
    """

    architecture = "late-conv"

    def __init__(self) -> None:
        super().__init__(32 * FEATURE_LEN)
        self.merge = nn.Conv1d(32 * NUM_SENSORS, 32, 1)

    def features(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        b = scans.shape[0]
        # channels-last memory is (b, position, 96 channels): the width-1 conv is one GEMM
        # (B*32, 96) @ (96, 32), and its output is already position-major
        maps = self.paths(_zero_absent(scans, present)).permute(0, 2, 3, 1)
        rows = maps.reshape(b * FEATURE_LEN, 32 * NUM_SENSORS)
        merged = F.linear(rows, self.merge.weight.view(32, -1), self.merge.bias)
        return F.relu(merged).reshape(b, FEATURE_LEN * 32)


class LateAcc(Late):
    """*Late (acc)*: sum the three sensors' maps (absent ones left out), then the ReLU.

    The masked sum of the three second convolutions is computed as one dense 48 -> 32
    convolution on the masked first-layer maps (:mod:`fusionrl.models.late_acc` explains why that is
    the same sum, and faster). Features flatten position-major, like every other network here.
    """

    architecture = "late-acc"

    def __init__(self) -> None:
        super().__init__(32 * FEATURE_LEN)

    def features(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        conv_params = self._pair_params()[:4]
        return flat(late_acc.trunk(planes(scans), present.to(scans.dtype), *conv_params).h2)

    def _pair_inputs(
        self,
        scans: torch.Tensor,
        present: torch.Tensor,
        next_scans: torch.Tensor,
        next_present: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """[s; s'] as (2B, 3, 1, 128) channels-last planes and a (2B, 3) float mask."""
        self.check_inputs(scans, present)
        self.check_inputs(next_scans, next_present)
        if scans.shape[0] != next_scans.shape[0]:
            raise ValueError(
                f"{self.architecture}: s and s' batches differ "
                f"({scans.shape[0]} and {next_scans.shape[0]} rows)"
            )
        x = planes(torch.cat((scans, next_scans)))
        return x, torch.cat((present, next_present)).to(scans.dtype)

    def _pair_params(self) -> tuple[torch.Tensor, ...]:
        """The parameters in :class:`fusionrl.models.late_acc.PairGrads` order (the four of the
        convolutions first, as :func:`fusionrl.models.late_acc.trunk` takes them)."""
        return (
            self.conv1.weight,
            _bias(self.conv1),
            self.conv2.weight,
            _bias(self.conv2),
            self.fc1.weight,
            self.fc1.bias,
            self.fc2.weight,
            self.fc2.bias,
        )

    def _fused_pass_fits(self) -> bool:
        """Whether the fused pass computes this network: its class changes nothing it reads.

        The pass reads the parameters, not ``features`` / ``head`` / ``forward``; a subclass
        overriding one of them trains through the generic autograd path instead, so it never
        silently trains the *Late (acc)* trunk in place of its own.
        """
        cls = type(self)
        return (
            not self.takes_prev_action
            and cls.fc1_input is QNetwork.fc1_input
            and cls.features is LateAcc.features
            and cls.head is QNetwork.head
            and cls.forward is QNetwork.forward
            and cls._pair_params is LateAcc._pair_params
        )

    def pair_forward(
        self,
        scans: torch.Tensor,
        present: torch.Tensor,
        next_scans: torch.Tensor,
        next_present: torch.Tensor,
        prev_action: torch.Tensor | None = None,
        next_prev_action: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, Any]:
        """One forward over the 2B rows of [s; s'], no autograd: (Q(s), Q(s'), tape).

        The learner's hot path (``fusionrl.learner.rules.dqn_update``): :meth:`pair_backward`
        applies the chain rule by hand over the first B rows only (autograd would carry a 2B-row
        graph back) and skips autograd's bookkeeping (docs/models.md). Falls back to
        :meth:`PairPath.pair_forward` when :meth:`_fused_pass_fits` says no.
        """
        if not self._fused_pass_fits():
            return super().pair_forward(
                scans, present, next_scans, next_present, prev_action, next_prev_action
            )
        x, mask = self._pair_inputs(scans, present, next_scans, next_present)
        return late_acc.pair_forward(x, mask, scans.shape[0], self._pair_params())

    def pair_fc1(self, tape: Any) -> torch.Tensor | None:
        if isinstance(tape, late_acc.PairTape):
            return tape.z1
        return super().pair_fc1(tape)

    def pair_backward(
        self, tape: Any, grad_q: torch.Tensor, grad_fc1: torch.Tensor | None = None
    ) -> None:
        """Accumulate dLoss/dparameters into ``.grad`` from dLoss/dQ(s) (and, if given,
        dLoss/d(fc1's output)), as backward() would."""
        if not isinstance(tape, late_acc.PairTape):
            super().pair_backward(tape, grad_q, grad_fc1)
            return
        grads = late_acc.pair_backward(tape, grad_q, grad_fc1)
        for param, grad in zip(self._pair_params(), grads, strict=True):
            if param.grad is None:
                param.grad = grad
            else:
                param.grad.add_(grad)


class AccDP(LateAcc):
    """*Acc + DP*: the *Late (acc)* network, refined with DropPath (Eq. 3) on its inputs.

    Same layers and parameter names as ``late-acc`` (Table I: the same 272,263), so a
    ``late-acc`` teacher's weights load straight into it; DropPath lives in
    :class:`models.DropPath`, applied by the refinement rule, not inside the network.
    """

    architecture = "acc-dp"


class ReadsPrevAction(QNetwork):
    """A variant beside Table I whose fc1 also reads the previous action, one-hot over
    :data:`PREV_ACTIONS` entries (the seven actions, then "none" at an episode's first state),
    after its network's features: 8 x 256 parameters more. A memory of one step, learned: what
    the no-undo and no-loop rules impose on a Table I network (docs/learning.md). Mixed in
    before the Table I class it extends."""

    takes_prev_action = True

    def fc1_input(
        self, scans: torch.Tensor, present: torch.Tensor, prev_action: torch.Tensor | None = None
    ) -> torch.Tensor:
        if prev_action is None:
            raise ValueError(f"{self.architecture}: needs the previous action (B,) as an input")
        feats = self.features(scans, present)
        onehot = F.one_hot(prev_action.long(), PREV_ACTIONS).to(feats.dtype)
        return torch.cat((feats, onehot), dim=1)


class LateAccPrev(ReadsPrevAction, LateAcc):
    """*late-acc-prev*: *Late (acc)* reading the previous action after its 1,024 fused features
    (fc1 1,032 -> 256). It trains through the generic autograd pass, not late-acc's fused one."""

    architecture = "late-acc-prev"

    def __init__(self) -> None:
        Late.__init__(self, 32 * FEATURE_LEN + PREV_ACTIONS)


class SinglePrev(ReadsPrevAction, Single):
    """*single-prev*: *Single* reading the previous action after its 1,024 features: the
    robot's lidar alone with the same memory, the comparator that tells fusion from memory."""

    architecture = "single-prev"

    def __init__(self) -> None:
        QNetwork.__init__(self, 32 * FEATURE_LEN + PREV_ACTIONS)
        self.conv1 = _conv(1, 16)
        self.conv2 = _conv(16, 32)


_REGISTRY: dict[str, Callable[[], QNetwork]] = {
    "single": Single,
    "early-small": EarlySmall,
    "early-large": EarlyLarge,
    "late-concat": LateConcat,
    "late-conv": LateConv,
    "late-acc": LateAcc,
    "acc-dp": AccDP,
    "late-acc-prev": LateAccPrev,
    "single-prev": SinglePrev,
}


def validate_architecture(name: str) -> str:
    """Return ``name`` if it is one of :data:`ALL_ARCHITECTURES` (Table I's seven and the
    variants), else raise naming the choices."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown architecture {name!r}; known: {', '.join(ALL_ARCHITECTURES)}")
    return name


def takes_prev_action(net: nn.Module) -> bool:
    """Whether ``net`` reads the previous action as an input (:class:`LateAccPrev`)."""
    return bool(getattr(net, "takes_prev_action", False))


def make_q_network(name: str, *, seed: int | None = None) -> QNetwork:
    """Build the network ``name`` (Table I's or a variant; PyTorch's default init; ``seed`` makes
    it repeatable)."""
    cls = _REGISTRY[validate_architecture(name)]
    if seed is None:
        return cls()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return cls()


def parameter_count(net: nn.Module) -> int:
    """Trainable parameters, as counted in Table I."""
    return sum(p.numel() for p in net.parameters() if p.requires_grad)
