"""Figures for docs/reliability.md: how quickly a query deadline stops a legal but expensive query,
and what full verification costs (the indexer's hash pass, a reader's CRC-checked full read).

    python bench/reliability.py
"""

from __future__ import annotations

import hashlib
import tempfile
import time
from pathlib import Path

import numpy as np

from ghost_logs.catalog.bounds import QueryLimits
from ghost_logs.catalog.catalog import Catalog
from ghost_logs.errors import QueryError
from ghost_logs.log.integrity import file_digest
from ghost_logs.log.reader import EpisodeReader
from ghost_logs.log.records import EpisodeInfo
from ghost_logs.log.writer import EpisodeWriter
from ghost_logs.testing.catalog import synthetic_catalog
from ghost_logs.testing.episodes import default_cameras

# A six-way self join of 40 rows: 4e9 rows to count, stoppable only by the deadline.
SLOW = ("(SELECT count(*) FROM episodes a, episodes b, episodes c, episodes d, episodes e, episodes f "
        "WHERE a.num_steps + b.num_steps + c.num_steps + d.num_steps + e.num_steps + f.num_steps >= 0) > 0")


def deadlines(root: Path) -> None:
    synthetic_catalog(root, 40, seed=2)
    for timeout_s in (0.5, 1.0, 2.0):
        with Catalog(root, limits=QueryLimits(timeout_s=timeout_s)) as cat:
            cat.episodes(limit=1)  # the connection is open: time the query alone
            t0 = time.perf_counter()
            try:
                cat.episodes(SLOW)
            except QueryError:
                pass
            print(f"deadline {timeout_s:.1f} s: the query stopped after {time.perf_counter() - t0:.2f} s")


def verification(root: Path) -> None:
    path = root / "big.mcap"
    cams = default_cameras(200, 200)
    rng = np.random.default_rng(0)
    with EpisodeWriter(path, EpisodeInfo(kind="teleop", embodiment="aloha-right", task="t"), cameras=cams) as w:
        for k in range(250):  # incompressible depth: 2 x 80 KB per step
            w.write_step(keypoints=np.full((4, 3), float(k)), gripper_opening_m=0.02,
                         depth_mm={c.name: rng.integers(0, 2**16, (200, 200), dtype=np.uint16) for c in cams})
    mb = path.stat().st_size / 1e6
    t0 = time.perf_counter()
    file_digest(path)
    t1 = time.perf_counter()
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 20):
            h.update(block)
    t2 = time.perf_counter()
    with EpisodeReader(path) as r:
        n = sum(1 for _ in r.iter_steps())
    t3 = time.perf_counter()
    print(f"{mb:.1f} MB episode: sha256 + data-section CRC {mb / (t1 - t0):.0f} MB/s "
          f"(sha256 alone {mb / (t2 - t1):.0f} MB/s); iter_steps over {n} steps with every chunk "
          f"CRC-checked {mb / (t3 - t2):.0f} MB/s")


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        deadlines(Path(tmp) / "ws")
        verification(Path(tmp))
