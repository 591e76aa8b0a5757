"""Flat Diffusion Policy baseline conditioned on the instruction embedding."""

from training.policies.dp.config import DpConfig
from training.policies.dp.model import DpPolicy

__all__ = ["DpConfig", "DpPolicy"]
