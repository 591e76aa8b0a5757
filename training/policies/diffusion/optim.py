"""Optimiser, learning-rate schedule and EMA of a diffusion policy, for the training runner.

AdamW (betas and weight decay of the config), diffusers' cosine schedule with linear warm-up, and
diffusers' ``EMAModel`` (the warm-up decay of Diffusion Policy: ``1 - (1 + step) ** -power``).
"""

from __future__ import annotations

import torch
from diffusers.optimization import get_scheduler
from diffusers.training_utils import EMAModel
from torch import nn

from training.policies.diffusion.config import DiffusionConfig


def make_optimizer(config: DiffusionConfig, model: nn.Module) -> torch.optim.AdamW:
    return torch.optim.AdamW(
        [p for p in model.parameters() if p.requires_grad],
        lr=config.lr, betas=config.betas, weight_decay=config.weight_decay,
    )


def make_lr_scheduler(config: DiffusionConfig, optimizer: torch.optim.Optimizer,
                      total_steps: int) -> torch.optim.lr_scheduler.LambdaLR:
    """Per-step schedule (call ``.step()`` after every optimiser step) over ``total_steps``."""
    return get_scheduler(config.lr_schedule, optimizer, num_warmup_steps=min(config.warmup_steps, total_steps),
                         num_training_steps=total_steps)


def make_ema(config: DiffusionConfig, model: nn.Module) -> EMAModel | None:
    """EMA of the weights when ``config.use_ema``, else None. Call ``ema.step(model.parameters())``
    after each optimiser step; evaluate with ``ema.store``/``copy_to``/``restore``; checkpoint
    ``ema.state_dict()``."""
    if not config.use_ema:
        return None
    return EMAModel(model.parameters(), decay=config.ema_max_decay, use_ema_warmup=True,
                    inv_gamma=1.0, power=config.ema_power)
