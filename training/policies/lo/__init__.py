"""π_lo: the goal-heatmap-conditioned Diffusion Policy of GHOST."""

from training.policies.lo.config import LoConfig
from training.policies.lo.model import LoPolicy

__all__ = ["LoConfig", "LoPolicy"]
