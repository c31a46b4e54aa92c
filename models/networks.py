"""The seven Q-networks of Table I behind one registry, :func:`make_q_network`.

Every network is called as ``net(scans, present)``: ``scans`` (B, 3, 128) float32 metres (sensor
0 is the robot's own lidar, 1 and 2 the corner lidars), ``present`` (B, 3) bool; it returns
(B, 7) Q-values, one per action of the arena (Sec. III).

The layer shapes are pinned by the parameter counts of Table I (Sec. IV): 1-D convolutions of
kernel width 5 over the 128 beams, stride 2 and padding 2 twice (128 -> 64 -> 32), 16 then 32
filters per sensor (48 and 96 in *Early (large)*), fc(256), fc(7), ReLU everywhere. In the late
models each sensor has its own two convolutions; they run as ONE grouped convolution
(``groups=3``), which has exactly the parameters of three separate ones and is much faster on
a CPU. The second convolution's ReLU comes after the merge (Sec. IV-B).

Missing sensors: *Late (acc)* and *Acc + DP* leave an absent sensor's path out of the sum (the
mask multiplies the path, which is what DropPath trains for); every other model sees an
absent sensor's scan as zeros, as the paper's robot did. ``docs/models.md`` adds the counts up.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn

from fusion.config.learner import ARCHITECTURES

NUM_SENSORS = 3
NUM_BEAMS = 128
NUM_ACTIONS = 7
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


def _conv(in_ch: int, out_ch: int, groups: int = 1) -> nn.Conv1d:
    return nn.Conv1d(in_ch, out_ch, KERNEL, stride=STRIDE, padding=PADDING, groups=groups)


def _planes(x: torch.Tensor) -> torch.Tensor:
    """(B, C, L) -> (B, C, 1, L) in channels-last memory, the layout :func:`_run` wants."""
    return x.unsqueeze(2).contiguous(memory_format=torch.channels_last)


def _flat(h: torch.Tensor) -> torch.Tensor:
    """Channels-last (B, C, 1, L) -> (B, L*C) features, position-major (index l*C + c).

    This is the memory order channels-last already has, so it is a view, not a copy; fc1's
    weight columns follow it.
    """
    return h.permute(0, 2, 3, 1).reshape(h.shape[0], -1)


def _run(conv: nn.Conv1d, x: torch.Tensor) -> torch.Tensor:
    """Apply a Conv1d's parameters as a 2-D convolution on channels-last (B, C, 1, L) input.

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


class QNetwork(nn.Module):
    """Base of the seven: checks the inputs and owns the fc(256) > fc(7) head."""

    architecture: str = ""

    def __init__(self, features: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(features, HIDDEN)
        self.fc2 = nn.Linear(HIDDEN, NUM_ACTIONS)

    def head(self, features: torch.Tensor) -> torch.Tensor:
        """(B, F) features, already through their ReLU -> (B, 7) Q-values."""
        return self.fc2(F.relu(self.fc1(features)))

    def features(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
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
        return self.head(self.features(scans, present))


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
        x = _planes(_zero_absent(scans[:, :1], present[:, :1]))
        return _flat(F.relu(_run(self.conv2, F.relu(_run(self.conv1, x)))))


class Early(QNetwork):
    """*Early*: the three scans as three input planes of the first convolution (Sec. IV-A)."""

    def __init__(self, filters1: int, filters2: int) -> None:
        super().__init__(filters2 * FEATURE_LEN)
        self.conv1 = _conv(NUM_SENSORS, filters1)
        self.conv2 = _conv(filters1, filters2)

    def features(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        x = _planes(_zero_absent(scans, present))
        return _flat(F.relu(_run(self.conv2, F.relu(_run(self.conv1, x)))))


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
        return _run(self.conv2, F.relu(_run(self.conv1, _planes(scans))))


class LateConcat(Late):
    """*Late (concat)*: concatenate the three 32x32 maps, ReLU, fc(256) on 3072 inputs."""

    architecture = "late-concat"

    def __init__(self) -> None:
        super().__init__(NUM_SENSORS * 32 * FEATURE_LEN)

    def features(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        return _flat(F.relu(self.paths(_zero_absent(scans, present))))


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
    """*Late (acc)*: sum the three sensors' maps (absent ones left out), then the ReLU."""

    architecture = "late-acc"

    def __init__(self) -> None:
        super().__init__(32 * FEATURE_LEN)

    def features(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        b = scans.shape[0]
        # one copy into sensor-major (B, 3, 32*32) order (index o*32 + l within a sensor),
        # then the masked sum as one bmm: measured 10x faster than a broadcast matmul or
        # mul+sum over the channels-last view at batch 32 and 256.
        maps = self.paths(scans).reshape(b, NUM_SENSORS, 32 * FEATURE_LEN)
        mask = present.to(maps.dtype).unsqueeze(1)  # (B, 1, 3)
        # sum over the present sensors only: (B, 1, 3) @ (B, 3, 1024) -> (B, 1, 1024)
        return F.relu(torch.bmm(mask, maps)).reshape(b, 32 * FEATURE_LEN)


class AccDP(LateAcc):
    """*Acc + DP*: the *Late (acc)* network, refined with DropPath (Eq. 3) on its inputs.

    Same layers and parameter names as ``late-acc`` (Table I: the same 272,263), so a
    ``late-acc`` teacher's weights load straight into it; DropPath lives in
    :class:`models.DropPath`, applied by the refinement rule, not inside the network.
    """

    architecture = "acc-dp"


_REGISTRY: dict[str, Callable[[], QNetwork]] = {
    "single": Single,
    "early-small": EarlySmall,
    "early-large": EarlyLarge,
    "late-concat": LateConcat,
    "late-conv": LateConv,
    "late-acc": LateAcc,
    "acc-dp": AccDP,
}


def validate_architecture(name: str) -> str:
    """Return ``name`` if it is one of :data:`ARCHITECTURES`, else raise naming the choices."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown architecture {name!r}; known: {', '.join(ARCHITECTURES)}")
    return name


def make_q_network(name: str, *, seed: int | None = None) -> QNetwork:
    """Build the Table I network ``name`` (PyTorch's default init; ``seed`` makes it repeatable)."""
    cls = _REGISTRY[validate_architecture(name)]
    if seed is None:
        return cls()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return cls()


def parameter_count(net: nn.Module) -> int:
    """Trainable parameters, as counted in Table I."""
    return sum(p.numel() for p in net.parameters() if p.requires_grad)
