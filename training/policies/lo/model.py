"""π_lo: Diffusion Policy over (images + goal heatmaps, state) -> 16-step absolute action chunk."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from training.policies.diffusion.model import DiffusionPolicy
from training.policies.lo.config import LoConfig


class LoPolicy(DiffusionPolicy):
    """Batch: ``rgb``, ``heatmaps`` (B, To, N, 3, H, W), ``state`` (B, To, 10) [+ ``action``]."""

    def __init__(self, config: LoConfig, stats: Mapping[str, Mapping[str, Any]] | None = None) -> None:
        super().__init__(config, stats)
