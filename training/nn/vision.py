"""Image encoders of the diffusion policies: a ResNet-18 with GroupNorm (the paper's, trained from
scratch) and a small conv net sized for CPUs, each followed by spatial-softmax keypoints.

Every encoder maps (B, C, H, W) float images to (B, feature_dim) features; any H, W works (the
spatial softmax pools whatever map the trunk leaves).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def group_norm(channels: int) -> nn.GroupNorm:
    # 16 channels per group, as Diffusion Policy's ResNet replaces BatchNorm (batch statistics
    # are unreliable with small batches and EMA weights).
    return nn.GroupNorm(max(1, channels // 16), channels)


def pixel_grid(h: int, w: int, like: torch.Tensor) -> torch.Tensor:
    """(H*W, 2) pixel positions as (x, y) in [-1, 1], row-major, on ``like``'s device and dtype."""
    ys = torch.linspace(-1.0, 1.0, h, device=like.device, dtype=like.dtype)
    xs = torch.linspace(-1.0, 1.0, w, device=like.device, dtype=like.dtype)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=-1)


class SpatialSoftmax(nn.Module):
    """Per keypoint channel, the softmax-weighted mean pixel position in [-1, 1]: (B, C, H, W) -> (B, 2K)."""

    def __init__(self, in_channels: int, num_kp: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(in_channels, num_kp, 1)
        self.num_kp = num_kp

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.proj(x)
        b, k, h, w = x.shape
        attn = F.softmax(x.reshape(b, k, h * w), dim=-1)
        return (attn @ pixel_grid(h, w, x)).reshape(b, 2 * k)


class BasicBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.norm1 = group_norm(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.norm2 = group_norm(c_out)
        self.shortcut = (
            nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), group_norm(c_out))
            if stride != 1 or c_in != c_out
            else nn.Identity()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = F.relu(self.norm1(self.conv1(x)))
        return F.relu(self.norm2(self.conv2(h)) + self.shortcut(x))


class ResNet18Trunk(nn.Sequential):
    """ResNet-18 without its pooling and classifier (stride 32, 512 channels), GroupNorm throughout."""

    out_channels = 512

    def __init__(self, in_channels: int = 3) -> None:
        layers: list[nn.Module] = [
            nn.Conv2d(in_channels, 64, 7, 2, 3, bias=False),
            group_norm(64),
            nn.ReLU(),
            nn.MaxPool2d(3, 2, 1),
        ]
        c = 64
        for c_out, stride in ((64, 1), (128, 2), (256, 2), (512, 2)):
            layers += [BasicBlock(c, c_out, stride), BasicBlock(c_out, c_out, 1)]
            c = c_out
        super().__init__(*layers)


class SmallConvTrunk(nn.Sequential):
    """A four-layer conv net (stride 4) for 64-96 px inputs on CPUs: ``width`` channels."""

    def __init__(self, in_channels: int = 3, width: int = 32) -> None:
        self.out_channels = width
        super().__init__(
            nn.Conv2d(in_channels, width // 2, 5, 2, 2),
            group_norm(width // 2),
            nn.ReLU(),
            nn.Conv2d(width // 2, width, 3, 2, 1),
            group_norm(width),
            nn.ReLU(),
            nn.Conv2d(width, width, 3, 1, 1),
            group_norm(width),
            nn.ReLU(),
            nn.Conv2d(width, width, 3, 1, 1),
        )


class ImageEncoder(nn.Module):
    """Trunk -> spatial softmax (``num_kp`` keypoints) -> linear -> (B, feature_dim)."""

    def __init__(self, kind: str, in_channels: int, feature_dim: int, num_kp: int, width: int = 32) -> None:
        super().__init__()
        if kind == "resnet18":
            self.trunk: nn.Module = ResNet18Trunk(in_channels)
            c = ResNet18Trunk.out_channels
        elif kind == "small":
            self.trunk = SmallConvTrunk(in_channels, width)
            c = width
        else:
            raise ValueError(f"unknown image encoder {kind!r}: use 'resnet18' or 'small'")
        self.pool = SpatialSoftmax(c, num_kp)
        self.out = nn.Linear(2 * num_kp, feature_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.pool(self.trunk(x)))


class HeatmapArgmin(nn.Module):
    """Reads goal heatmaps without a conv net: per channel, the soft arg-min pixel in [-1, 1] and
    the heatmap's minimum: (B, C, H, W) -> (B, 3C) as (x, y, min) per channel.

    The paper's heatmaps are ``sqrt(distance to the keypoint's pixel / diagonal)``, lowest (0) at
    the keypoint, so ``softmax(-beta * H)`` over pixels concentrates on that pixel and its mean
    position is the keypoint's pixel, differentiably and at any resolution. The minimum says how
    far outside the image a keypoint lies (0 when it is in view). A trained conv trunk has to learn
    this reading first, which costs most of a CPU training budget (see docs/training.md).
    """

    def __init__(self, channels: int, beta: float = 30.0) -> None:
        super().__init__()
        # Learned sharpness per channel (log-parametrised, positive), as a spatial softmax's temperature.
        self.log_beta = nn.Parameter(torch.full((channels,), float(beta)).log())
        self.channels = channels

    def forward(self, heatmaps: torch.Tensor) -> torch.Tensor:
        b, c, h, w = heatmaps.shape
        if c != self.channels:
            raise ValueError(f"HeatmapArgmin was built for {self.channels} channels, got {c}")
        flat = heatmaps.reshape(b, c, h * w)
        attn = F.softmax(-self.log_beta.exp().view(1, c, 1) * flat, dim=-1)
        xy = attn @ pixel_grid(h, w, heatmaps)  # (B, C, 2)
        return torch.cat([xy, flat.amin(dim=-1, keepdim=True)], dim=-1).reshape(b, 3 * c)
