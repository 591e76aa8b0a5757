from __future__ import annotations

import pytest

from training.eval.config import RolloutConfig

# Tiny frames and short time limits keep rollouts quick on software OpenGL.
SMALL = RolloutConfig(width=48, height=36, max_steps=200)


@pytest.fixture
def small() -> RolloutConfig:
    return SMALL


@pytest.fixture(scope="session", autouse=True)
def one_torch_thread():
    """Two torch threads per process oversubscribe a shared 2-core machine many times over."""
    import torch

    torch.set_num_threads(1)
