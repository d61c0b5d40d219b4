"""The two-branch CNN of the 2024 paper (Sec. 4.5, Fig. 8, Table II) and the ref. [27] baseline.

Each branch takes one half of the 12 x N feature matrix (F/T: rows 0-5, IMU: rows 6-11),
flattens it, zero-pads it to the smallest square S x S (S = ceil(sqrt(6 N))) and runs the
Table II conv block: 3x3 conv (16 ch) - ReLU - 2x2 max-pool - 3x3 conv (32 ch) - ReLU -
2x2 max-pool (padding 1, so a 71 x 71 map gives Table II's [16,71,71] ... [32,17,17]),
then a fully connected layer. The two outputs are concatenated and a last fully connected
layer gives (H, D1, D2) in standardised units.
"""

from __future__ import annotations

import math

import torch
from torch import nn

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


class TwoBranchCNN(nn.Module):
    """Input (B, 12, N) -> output (B, 3) = standardised (H, D1, D2)."""

    def __init__(self, n_features: int, hidden: int = 64) -> None:
        super().__init__()
        self.n_features = int(n_features)
        self.hidden = int(hidden)
        side = map_side(n_features)
        self.ft_branch = _Branch(side, hidden)
        self.imu_branch = _Branch(side, hidden)
        self.head = nn.Linear(2 * hidden, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 3 or x.shape[1] != 12 or x.shape[2] != self.n_features:
            raise ValueError(f"expected input (B, 12, {self.n_features}), got {tuple(x.shape)}")
        out: torch.Tensor = self.head(torch.cat([self.ft_branch(x[:, :6]), self.imu_branch(x[:, 6:])], dim=1))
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
