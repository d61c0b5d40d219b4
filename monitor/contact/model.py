"""The two-branch CNN of the 2024 paper (Sec. 4.5, Fig. 8, Table II) and the ref. [27] baseline.

Each branch takes one half of the 12 x N feature matrix (F/T: rows 0-5, IMU: rows 6-11),
flattens it, zero-pads it to the smallest square S x S (S = ceil(sqrt(6 N))) and runs the
Table II conv block: 3x3 conv (16 ch) - ReLU - 2x2 max-pool - 3x3 conv (32 ch) - ReLU -
2x2 max-pool (padding 1, so a 71 x 71 map gives Table II's [16,71,71] ... [32,17,17]),
then a fully connected layer. The two outputs are concatenated and a last fully connected
layer gives (H, D1, D2) in standardised units.

Extension (docs/contact.md): with ``n_stats_cols`` > 0 the input carries, after the N detail
columns, ``n_stats_cols`` columns of segment-level statistics per row (the steady force /
torque / rate levels the detail coefficients do not hold); a third sub-pipeline standardises
them (mean/std buffers set from the training rows, saved with the weights) and passes them
through two fully connected layers; its output joins the two branches' before the last layer.
With ``readout_modes`` > 0 a mode-gated linear readout of the same standardised statistics
(:class:`~monitor.contact.readout.ModeReadout`, fitted in closed form after training) is
blended into the output per mode and parameter. With ``n_release_cols`` > 0 (v11) the input
carries, after the statistics, that many columns of the release block
(:func:`~monitor.contact.features.release_window`): the conv branches and the statistics
sub-pipeline do not see them; standardised by their own buffers, they are appended to the
readout's input (its D2 regressions and release gate only, :func:`~monitor.contact.readout.fit_readout`).
"""

from __future__ import annotations

import math
from typing import cast

import torch
from torch import nn

from monitor.contact.readout import ModeReadout

__all__ = ["map_side", "ConvBlock", "TwoBranchCNN", "Ref27Net", "REF27_INPUTS"]

REF27_INPUTS: tuple[str, ...] = (
    "longitudinal_velocity_m_s",
    "slip_angle_rad",
    "steering_angle_rad",
    "vertical_force_n",
    "wheel_rotation_speed_rad_s",
)


def map_side(n_features: int) -> int:
    """S: side of the square map a 6 x N half is reshaped to."""
    if n_features < 1:
        raise ValueError(f"n_features must be >= 1, got {n_features}")
    return int(math.ceil(math.sqrt(6 * n_features)))


class ConvBlock(nn.Sequential):
    """Table II: Conv2d(1, 16, 3, pad 1), ReLU, MaxPool(2), Conv2d(16, 32, 3, pad 1), ReLU, MaxPool(2)."""

    def __init__(self) -> None:
        super().__init__(
            nn.Conv2d(1, 16, 3, padding=1),
            nn.ReLU(),
            nn.MaxPool2d(2),
            nn.Conv2d(16, 32, 3, padding=1),
            nn.ReLU(),
            nn.MaxPool2d(2),
        )


class _Branch(nn.Module):
    def __init__(self, side: int, hidden: int) -> None:
        super().__init__()
        self.side = side
        self.conv = ConvBlock()
        self.fc = nn.Linear(32 * (side // 2 // 2) ** 2, hidden)

    def forward(self, half: torch.Tensor) -> torch.Tensor:
        b = half.shape[0]
        flat = half.reshape(b, -1)
        pad = self.side * self.side - flat.shape[1]
        flat = nn.functional.pad(flat, (0, pad))
        y = self.conv(flat.reshape(b, 1, self.side, self.side))
        return torch.relu(self.fc(y.flatten(1)))


class _StatsBranch(nn.Module):
    """Segment-level statistics (B, 12, K) -> standardised -> FC - ReLU - FC - ReLU."""

    def __init__(self, n_in: int, hidden: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(n_in))
        self.register_buffer("std", torch.ones(n_in))
        self.net = nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())

    mean: torch.Tensor
    std: torch.Tensor

    def standardise(self, s: torch.Tensor) -> torch.Tensor:
        """(B, 12, K) statistics -> (B, 12 K) standardised (the input of the layers and of the readout)."""
        return (s.reshape(s.shape[0], -1) - self.mean) / self.std.clamp_min(1e-9)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.net(self.standardise(s))
        return out


class TwoBranchCNN(nn.Module):
    """Input (B, 12, N + n_stats_cols + n_release_cols) -> output (B, 3) = standardised (H, D1, D2).

    ``n_features`` is N, the DWT detail columns (it sets the map side S); ``n_stats_cols``
    (default 0: the paper's network exactly) adds the statistics sub-pipeline;
    ``readout_modes`` (default 0: none; needs the statistics) adds the mode-gated linear
    readout for that many motion modes (its buffers are zero, i.e. the CNN alone, until
    :meth:`~monitor.contact.readout.ModeReadout.set_fit`); ``readout_release`` gives it the
    release branch of the feet's D2 (:class:`~monitor.contact.readout.ModeReadout`);
    ``n_release_cols`` appends the release block (12, n_release_cols) to the readout's input;
    ``release_pitch`` (v12) says that block's pitch row is filled (its readout was fitted with it).
    """

    release_mean: torch.Tensor
    release_std: torch.Tensor

    def __init__(
        self,
        n_features: int,
        hidden: int = 64,
        n_stats_cols: int = 0,
        stats_hidden: int = 64,
        branch_dropout: float = 0.0,
        readout_modes: int = 0,
        readout_release: bool = False,
        n_release_cols: int = 0,
        release_pitch: bool = False,
    ) -> None:
        super().__init__()
        if n_release_cols < 0 or (n_release_cols and not n_stats_cols):
            raise ValueError(f"n_release_cols must be >= 0 and needs n_stats_cols > 0, got {n_release_cols}")
        if release_pitch and not n_release_cols:
            raise ValueError("release_pitch needs the release block (n_release_cols > 0)")
        if not 0.0 <= branch_dropout < 1.0:
            raise ValueError(f"branch_dropout must be in [0, 1), got {branch_dropout}")
        if n_stats_cols < 0:
            raise ValueError(f"n_stats_cols must be >= 0, got {n_stats_cols}")
        if readout_modes < 0 or (readout_modes and not n_stats_cols):
            raise ValueError(f"readout_modes must be >= 0 and needs n_stats_cols > 0, got {readout_modes}")
        self.n_features = int(n_features)
        self.hidden = int(hidden)
        self.n_stats_cols = int(n_stats_cols)
        self.stats_hidden = int(stats_hidden) if n_stats_cols else 0
        side = map_side(n_features)
        self.ft_branch = _Branch(side, hidden)
        self.imu_branch = _Branch(side, hidden)
        self.stats_branch: _StatsBranch | None = (
            _StatsBranch(12 * self.n_stats_cols, self.stats_hidden) if self.n_stats_cols else None
        )
        # dropout on the two conv branches' outputs while training (regularisation; no weights)
        self.branch_dropout = nn.Dropout(branch_dropout)
        self.head = nn.Linear(2 * hidden + self.stats_hidden, 3)
        self.readout_modes = int(readout_modes)
        self.n_release_cols = int(n_release_cols)
        # v12: the release block's pitch row (features.release_pitch) is filled; no tensors of its
        # own (the readout's weights use it), recorded in the checkpoint's metadata
        self.release_pitch = bool(release_pitch)
        self.readout: ModeReadout | None = (
            ModeReadout(12 * (self.n_stats_cols + self.n_release_cols), self.readout_modes, release=readout_release)
            if self.readout_modes
            else None
        )
        if self.n_release_cols:
            self.register_buffer("release_mean", torch.zeros(12 * self.n_release_cols))
            self.register_buffer("release_std", torch.ones(12 * self.n_release_cols))

    @property
    def input_width(self) -> int:
        """Columns of the input matrix: N + n_stats_cols + n_release_cols."""
        return self.n_features + self.n_stats_cols + self.n_release_cols

    def set_stats_normalisation(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Standardisation of the flattened (12 * n_stats_cols) statistics (from training rows)."""
        if self.stats_branch is None:
            raise ValueError("this network has no statistics sub-pipeline")
        self.stats_branch.mean.copy_(mean.reshape(-1))
        self.stats_branch.std.copy_(std.reshape(-1).clamp_min(1e-6))

    def set_release_normalisation(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Standardisation of the flattened (12 * n_release_cols) release block (from training rows)."""
        if not self.n_release_cols:
            raise ValueError("this network has no release block")
        self.release_mean.copy_(mean.reshape(-1))
        self.release_std.copy_(std.reshape(-1).clamp_min(1e-6))

    def readout_input(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 12, input_width) -> (B, 12 (n_stats_cols + n_release_cols)): the readout's
        standardised input (the statistics, then the release block, as :meth:`forward` builds it)."""
        if self.stats_branch is None:
            raise ValueError("this network has no statistics sub-pipeline")
        n, k = self.n_features, self.n_stats_cols
        z = self.stats_branch.standardise(x[:, :, n : n + k])
        if not self.n_release_cols:
            return z
        r = (x[:, :, n + k :].reshape(x.shape[0], -1) - self.release_mean) / self.release_std.clamp_min(1e-9)
        return torch.cat([z, r], dim=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 3 or x.shape[1] != 12 or x.shape[2] != self.input_width:
            raise ValueError(f"expected input (B, 12, {self.input_width}), got {tuple(x.shape)}")
        n = self.n_features
        return self.after_branches(x, torch.cat([self.ft_branch(x[:, :6, :n]), self.imu_branch(x[:, 6:, :n])], dim=1))

    def after_branches(self, x: torch.Tensor, branches: torch.Tensor) -> torch.Tensor:
        """The rest of :meth:`forward` from the two conv branches' outputs ``branches`` (B, 2 hidden):
        the statistics sub-pipeline, the head and the readout."""
        n = self.n_features
        parts = [self.branch_dropout(branches)]
        z = None
        if self.stats_branch is not None:
            z = self.stats_branch.standardise(x[:, :, n : n + self.n_stats_cols])
            parts.append(self.stats_branch.net(z))
        out: torch.Tensor = self.head(torch.cat(parts, dim=1))
        if self.readout is not None and z is not None:
            if self.n_release_cols:
                k = n + self.n_stats_cols
                r = (x[:, :, k:].reshape(x.shape[0], -1) - self.release_mean) / self.release_std.clamp_min(1e-9)
                z = torch.cat([z, r], dim=1)
            out = self.readout(z, out)
        return out


def _grouped(a: nn.Conv2d, b: nn.Conv2d) -> nn.Conv2d:
    """One ``groups=2`` convolution holding ``a`` (input channel group 0) and ``b`` (group 1)."""
    if a.bias is None or b.bias is None or a.weight.shape != b.weight.shape or a.padding != (1, 1):
        raise ValueError("the two branches' convolutions must be ConvBlock's (3 x 3, padding 1, biases)")
    g = nn.Conv2d(2 * a.in_channels, 2 * a.out_channels, 3, padding=1, groups=2)
    with torch.no_grad():
        g.weight.copy_(torch.cat([a.weight, b.weight]))
        assert g.bias is not None
        g.bias.copy_(torch.cat([a.bias, b.bias]))
    return g


class InferenceNet(nn.Module):
    """A trained :class:`TwoBranchCNN` for inference, its two conv branches run as one grouped
    convolution per layer (``groups=2``: the F/T map and the IMU map as two channels of one
    input): one dispatch per layer instead of two, ~0.2 ms less per impact on one thread. The
    weights are copies of ``net``'s (taken at construction); the statistics, head and readout
    are ``net``'s own (:meth:`TwoBranchCNN.after_branches`). Eval mode only (no dropout). The
    arithmetic per output channel is the branches'; the estimator traces and freezes it
    (a test holds it to the eager network)."""

    def __init__(self, net: TwoBranchCNN) -> None:
        super().__init__()
        a, b = net.ft_branch, net.imu_branch
        self.net = net.eval()
        self.n_features = net.n_features
        self.side = a.side
        c1a, c2a, c1b, c2b = (cast(nn.Conv2d, m) for m in (a.conv[0], a.conv[3], b.conv[0], b.conv[3]))
        self.c1 = _grouped(c1a, c1b)
        self.c2 = _grouped(c2a, c2b)
        self.fc_a, self.fc_b = a.fc, b.fc
        self.split = c2a.out_channels
        self.pool = nn.MaxPool2d(2)
        self.eval()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        bsz, n, s = x.shape[0], self.n_features, self.side
        h = x[:, :, :n].reshape(bsz, 2, -1)  # rows 0-5 (F/T) and 6-11 (IMU), each flattened as a branch does
        h = nn.functional.pad(h, (0, s * s - h.shape[2])).reshape(bsz, 2, s, s)
        y = self.pool(torch.relu(self.c2(self.pool(torch.relu(self.c1(h))))))
        ya, yb = y[:, : self.split].flatten(1), y[:, self.split :].flatten(1)
        branches = torch.cat([torch.relu(self.fc_a(ya)), torch.relu(self.fc_b(yb))], dim=1)
        out: torch.Tensor = self.net.after_branches(x, branches)
        return out


class Ref27Net(nn.Module):
    """Baseline after the paper's ref. [27]: a feed-forward net on five wheel-level signals.

    Inputs (standardised): longitudinal velocity, slip angle (= heading angle), steering
    angle (0), vertical force (F/T), wheel rotation speed; outputs (H, D1, D2) standardised.
    Two hidden layers of 32 tanh units (the reference's exact sizes are not given in the paper).
    """

    def __init__(self, hidden: int = 32) -> None:
        super().__init__()
        self.hidden = int(hidden)
        self.net = nn.Sequential(
            nn.Linear(len(REF27_INPUTS), hidden),
            nn.Tanh(),
            nn.Linear(hidden, hidden),
            nn.Tanh(),
            nn.Linear(hidden, 3),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.net(x)
        return out
