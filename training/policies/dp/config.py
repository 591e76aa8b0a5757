"""Flat DP configuration: π_lo's architecture conditioned on the MiniLM instruction embedding
(384-D, appended once to the global conditioning vector, as the paper does with its text
features) instead of goal heatmaps."""

from __future__ import annotations

from dataclasses import dataclass

from ghost_logs.errors import TrainingError
from training.policies.diffusion.config import DiffusionConfig
from training.policies.lo.config import paper_overrides

INSTRUCTION_DIM = 384


@dataclass
class DpConfig(DiffusionConfig):
    heatmap_mode: str = "none"
    cond_keys: tuple[tuple[str, int], ...] = (("instruction_emb", INSTRUCTION_DIM),)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.heatmap_mode != "none":
            raise TrainingError("DpConfig is the flat baseline: it sees no goal heatmaps (heatmap_mode 'none')")

    @classmethod
    def cpu(cls) -> DpConfig:
        return cls()

    @classmethod
    def paper(cls) -> DpConfig:
        return cls(**paper_overrides())
