"""Run as a subprocess by the interrupt test: records steps until Ctrl-C, printing each step written."""

from __future__ import annotations

import sys

import numpy as np

from ghost_logs.log.records import EpisodeInfo
from ghost_logs.log.writer import EpisodeWriter
from ghost_logs.testing.episodes import default_cameras

path = sys.argv[1]
cams = default_cameras(32, 24)
rng = np.random.default_rng(0)
info = EpisodeInfo(kind="teleop", embodiment="aloha-right", task="mug-in-bin", seed=0)
with EpisodeWriter(path, info, cameras=cams, small_chunk_steps=5, chunk_size=16 * 1024) as w:
    k = 0
    while True:
        w.write_step(
            keypoints=np.full((4, 3), float(k)), gripper_opening_m=0.01 * (k % 8),
            color={c.name: rng.integers(0, 256, (24, 32, 3), dtype=np.uint8) for c in cams},
            depth_mm={c.name: np.full((24, 32), k, dtype=np.uint16) for c in cams},
        )
        k += 1
        print(k, flush=True)
