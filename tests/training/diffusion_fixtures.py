"""Small configs and synthetic batches for the diffusion-policy tests (π_lo, DP, U-Net)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from training.policies.diffusion.config import DiffusionConfig


def tiny(config: DiffusionConfig, **overrides) -> DiffusionConfig:
    """A preset shrunk to test size, keeping its structure (encoder kind, heatmap mode, cond keys)."""
    small = {"image_size": (16, 16), "feature_dim": 8, "num_kp": 4, "encoder_width": 8, "down_dims": (16, 32),
             "step_embed_dim": 16, "num_inference_steps": 4}
    small.update(overrides)
    return replace(config, **small)


def random_stats(dim: int = 10, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    lo = rng.uniform(-1.0, 0.0, dim)
    return {"min": lo, "max": lo + rng.uniform(0.05, 2.0, dim)}


def make_batch(config: DiffusionConfig, batch_size: int = 3, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    b, to, n = batch_size, config.obs_horizon, len(config.cameras)
    h, w = config.image_size
    batch = {
        "rgb": torch.rand((b, to, n, 3, h, w), generator=g),
        "heatmaps": torch.rand((b, to, n, 3, h, w), generator=g),
        "state": torch.rand((b, to, config.state_dim), generator=g) * 2 - 1,
        "action": torch.rand((b, config.horizon, config.action_dim), generator=g) * 2 - 1,
        "action_is_pad": torch.zeros((b, config.horizon), dtype=torch.bool),
    }
    for key, dim in config.cond_keys:
        batch[key] = torch.randn((b, dim), generator=g)
    return batch


@pytest.fixture
def one_torch_thread():
    """Run torch on one thread: on a shared 2-core machine two OpenMP threads per process
    oversubscribe the cores and a tiny model's step gets ~20x slower."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
