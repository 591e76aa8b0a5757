from __future__ import annotations

import numpy as np

from ghost_logs import EpisodeReader
from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode


def test_step_k_of_a_long_episode_reads_a_small_part_of_the_file(tmp_path):
    path = write_synthetic_episode(tmp_path / "long.mcap", num_steps=600, seed=2, cameras=default_cameras(96, 72),
                                   chunk_size=256 * 1024)
    with EpisodeReader(path) as r:
        size = r.file_size
        opened = r.bytes_read
        assert opened < 0.02 * size, (opened, size)  # opening: header, summary, record, calibration chunk
        for k in (0, 311, 599):
            before = r.bytes_read
            step = r.step(k)
            read = r.bytes_read - before
            assert step.index == k and step.depth_mm["left"].shape == (72, 96)
            assert read < 0.05 * size, f"step {k} read {read} of {size} bytes"
        # and the trajectory (no images) reads only the small chunks
        before = r.bytes_read
        traj = r.trajectory()
        assert np.isfinite(traj["keypoints"]).all()
        assert r.bytes_read - before < 0.10 * size
