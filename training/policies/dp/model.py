"""Flat Diffusion Policy: (images, state, instruction embedding) -> 16-step absolute action chunk."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from training.policies.diffusion.model import DiffusionPolicy
from training.policies.dp.config import DpConfig


class DpPolicy(DiffusionPolicy):
    """Batch: ``rgb`` (B, To, N, 3, H, W), ``state`` (B, To, 10), ``instruction_emb`` (B, 384) [+ ``action``]."""

    def __init__(self, config: DpConfig, stats: Mapping[str, Mapping[str, Any]] | None = None) -> None:
        super().__init__(config, stats)
