"""Bytes and requests against object storage: ``python -m bench.remote [--episodes N] [--quick]``.

Runs against moto's S3 server on 127.0.0.1 (a free port, dummy credentials), so the figures are
bytes and request counts, not latencies. Every request the platform makes goes through
:mod:`ghost_logs.storage`; this counts them there (range reads, listings, HEADs):

* a 640x480 sim episode (mug-in-bin, seed 0; ``--quick``: a 64x48 synthetic one): bytes to open
  it, and for random ``step(k)`` the bytes fetched over the bytes of the chunks holding step k;
  ``iter_steps`` over the file size;
* indexing that episode remotely: bytes fetched over its summary section;
* filling the training frame cache from it (what ``ghost train -w s3://...`` does once per
  episode and size): bytes and requests over the file size;
* ``N`` small remote episodes: a cold index, then a warm re-index with nothing changed.
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import tempfile
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ghost_logs import storage

BUCKET = "ghost-bench"


@contextmanager
def moto_s3() -> Iterator[str]:
    """An S3 API on loopback with one bucket; yields its endpoint."""
    import boto3
    from moto.server import ThreadedMotoServer

    env = {"AWS_ACCESS_KEY_ID": "bench", "AWS_SECRET_ACCESS_KEY": "bench", "AWS_DEFAULT_REGION": "us-east-1"}
    saved = {k: os.environ.get(k) for k in [*env, "AWS_ENDPOINT_URL", "GHOST_CACHE"]}
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    os.environ.update(env, AWS_ENDPOINT_URL=f"http://{host}:{port}")
    boto3.client("s3").create_bucket(Bucket=BUCKET)
    try:
        with tempfile.TemporaryDirectory() as cache:
            os.environ["GHOST_CACHE"] = cache
            yield os.environ["AWS_ENDPOINT_URL"]
    finally:
        server.stop()
        for k, v in saved.items():
            os.environ.pop(k, None) if v is None else os.environ.__setitem__(k, v)


@contextmanager
def counted() -> Iterator[Counter[str]]:
    """Counts of what :mod:`ghost_logs.storage` asks of the server while the block runs."""
    c: Counter[str] = Counter()
    fetch, list_files, stat, sha = (storage.RangeReader._fetch, storage.list_files, storage.stat,
                                    storage.recorded_sha256)

    def _fetch(self: storage.RangeReader, start: int, end: int) -> bytes:
        data = fetch(self, start, end)
        c["range_requests"] += 1
        c["bytes"] += len(data)
        return data

    def _list(url: str, suffix: str) -> dict[str, storage.Stat]:
        c["listings"] += 1
        return list_files(url, suffix)

    def _stat(where: storage.Location) -> storage.Stat | None:
        c["heads"] += isinstance(where, str)
        return stat(where)

    def _sha(url: str) -> str | None:
        c["heads"] += 1
        return sha(url)

    storage.RangeReader._fetch, storage.list_files = _fetch, _list  # type: ignore[method-assign]
    storage.stat, storage.recorded_sha256 = _stat, _sha
    try:
        yield c
    finally:
        storage.RangeReader._fetch, storage.list_files = fetch, list_files  # type: ignore[method-assign]
        storage.stat, storage.recorded_sha256 = stat, sha


def summary_bytes(path: Path) -> int:
    """The summary section's size (summary start .. end of file), from the footer."""
    data = path.read_bytes()
    return len(data) - struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]


def episode_figures(local: Path, url: str, rng: np.random.Generator, picks: int) -> dict[str, Any]:
    from mcap.reader import make_reader

    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.log.reader import EpisodeReader

    with open(local, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    out: dict[str, Any] = {"file_bytes": local.stat().st_size, "chunks": len(chunks),
                           "summary_bytes": summary_bytes(local)}
    with EpisodeReader(url) as r:
        out.update(open_bytes=r.bytes_fetched, open_requests=r.requests, steps=r.num_steps)
        ratios = []
        for k in rng.choice(r.num_steps, min(picks, r.num_steps), replace=False):
            t = int(r.step_times_ns[k])
            held = sum(c.chunk_length for c in chunks if c.message_start_time <= t <= c.message_end_time)
            before = r.bytes_fetched
            r.step(int(k))
            ratios.append((r.bytes_fetched - before) / held)
        out.update(step_ratio_max=max(ratios), step_ratio_mean=float(np.mean(ratios)))
    with EpisodeReader(url) as r:
        before, req = r.bytes_fetched, r.requests
        n = sum(1 for _ in r.iter_steps())
        out.update(iter_bytes_over_file=(r.bytes_fetched - before) / out["file_bytes"],
                   iter_requests=r.requests - req, iter_steps=n)
    ws = url.rsplit("/episodes/", 1)[0]
    with counted() as c:
        report = index_workspace(ws)
    assert not report.invalid, report.invalid
    out.update(index_bytes=c["bytes"], index_range_requests=c["range_requests"], index_heads=c["heads"],
               index_listings=c["listings"],
               index_over_summary_kib=(c["bytes"] - out["summary_bytes"]) / 1024)
    out.update(frame_cache_fill(local, url, tmp_root=Path(local).parent))
    return out


def frame_cache_fill(local: Path, url: str, tmp_root: Path) -> dict[str, Any]:
    """Bytes and requests to decode the remote episode into the frame cache (one size), and seconds."""
    from ghost_logs.log.reader import EpisodeReader
    from training.frame_cache import load_cached

    with EpisodeReader(local) as r:
        cams = tuple(sorted(r.cameras))
    t = time.perf_counter()
    with counted() as c:
        load_cached(tmp_root / "frames", url, storage.sha256_of(local), (224, 224), cams)
    return {"cache_fill_bytes_over_file": c["bytes"] / local.stat().st_size,
            "cache_fill_range_requests": int(c["range_requests"]), "cache_fill_heads": int(c["heads"]),
            "cache_fill_seconds": round(time.perf_counter() - t, 2)}


def many_figures(tmp: Path, n: int) -> dict[str, Any]:
    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.testing.episodes import write_synthetic_episode

    ws = f"s3://{BUCKET}/many"
    for i in range(n):
        p = write_synthetic_episode(tmp / f"m{i}.mcap", num_steps=5, seed=i, task="mug-in-bin")
        storage.publish(Path(p), f"{ws}/episodes/m{i:05d}.mcap")
        Path(p).unlink()
    out: dict[str, Any] = {"episodes": n}
    for label in ("cold", "warm"):
        t = time.perf_counter()
        with counted() as c:
            report = index_workspace(ws)
        out[label] = {"seconds": round(time.perf_counter() - t, 2), "files_read": report.files_read,
                      **{k: int(v) for k, v in c.items()}}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.remote", description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1000, help="small episodes for the re-index figure")
    ap.add_argument("--picks", type=int, default=20, help="random steps to read")
    ap.add_argument("--quick", action="store_true", help="a 64x48 synthetic episode, 50 small ones")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as d, moto_s3():
        tmp = Path(d)
        if args.quick:
            from ghost_logs.testing.episodes import write_synthetic_episode

            local = Path(write_synthetic_episode(tmp / "one.mcap", num_steps=60, seed=0, with_images=True))
        else:
            from bench.read import record_episode

            local = record_episode(tmp)
        url = f"s3://{BUCKET}/one/episodes/{local.name}"
        storage.publish(local, url)
        figures = {"episode": episode_figures(local, url, rng, args.picks),
                   "reindex": many_figures(tmp, 50 if args.quick else args.episodes)}
    print(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
