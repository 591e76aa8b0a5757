"""Min-max normalisation to [-1, 1] with the statistics held as buffers, so they travel in the
model's state dict (and so in every checkpoint) and cannot drift from the weights they trained."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import nn

# A dimension whose range is below this (e.g. a constant gripper opening) maps to 0 instead of
# dividing by ~0; its value is restored exactly on the way back.
MIN_HALF_RANGE = 1e-4


class MinMaxNormalizer(nn.Module):
    """``x -> 2 (x - min) / (max - min) - 1`` per last-axis dimension, and back.

    Buffers are float64 so a round trip is exact to float64 precision; outputs take the input's dtype.
    """

    def __init__(self, dim: int, stats: Mapping[str, Any] | None = None) -> None:
        super().__init__()
        lo = -np.ones(dim) if stats is None else np.asarray(stats["min"], dtype=np.float64).reshape(-1)
        hi = np.ones(dim) if stats is None else np.asarray(stats["max"], dtype=np.float64).reshape(-1)
        if lo.shape != (dim,) or hi.shape != (dim,):
            raise ValueError(f"normalisation stats must have {dim} dims, got min {lo.shape}, max {hi.shape}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo)):
            raise ValueError("normalisation stats must be finite with max >= min in every dimension")
        self.register_buffer("min", torch.tensor(lo, dtype=torch.float64))
        self.register_buffer("max", torch.tensor(hi, dtype=torch.float64))

    def _mid_half(self) -> tuple[torch.Tensor, torch.Tensor]:
        return (self.max + self.min) / 2, ((self.max - self.min) / 2).clamp_min(MIN_HALF_RANGE)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        mid, half = self._mid_half()
        return ((x.to(torch.float64) - mid) / half).to(x.dtype)

    def unnormalize(self, z: torch.Tensor) -> torch.Tensor:
        mid, half = self._mid_half()
        return (z.to(torch.float64) * half + mid).to(z.dtype)


def minmax_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """Per-dimension min and max of ``values`` (..., D) -> {"min": (D,), "max": (D,)} float64."""
    v = np.asarray(values, dtype=np.float64)
    v = v.reshape(-1, v.shape[-1])
    return {"min": v.min(axis=0), "max": v.max(axis=0)}
