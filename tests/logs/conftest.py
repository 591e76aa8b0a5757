from __future__ import annotations

import numpy as np
import pytest

from ghost_logs.log.records import CameraSpec, EpisodeInfo
from ghost_logs.testing.episodes import look_at, write_synthetic_episode


def make_camera(name: str, fmt: str = "png", w: int = 32, h: int = 24, depth: bool = True) -> CameraSpec:
    K = np.array([[30.0, 0, (w - 1) / 2], [0, 30.0, (h - 1) / 2], [0, 0, 1]])
    return CameraSpec(name, K, w, h, look_at(np.array([0.4, -0.5, 0.5]), np.zeros(3)),
                      D=np.array([0.01, -0.002, 0.0, 0.0, 0.0]), has_depth=depth, color_format=fmt)


@pytest.fixture
def info() -> EpisodeInfo:
    return EpisodeInfo(kind="teleop", embodiment="aloha-right", task="mug-in-bin",
                       instruction="put the red mug in the bin", objects=["red_mug"], seed=3)


@pytest.fixture
def episode(tmp_path):
    return write_synthetic_episode(tmp_path / "ep.mcap", num_steps=40, seed=1)
