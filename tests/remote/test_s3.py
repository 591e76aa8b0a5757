"""Episodes, catalog, splits and exports on an S3 API (moto on loopback, see conftest)."""

from __future__ import annotations

import hashlib
import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from ghost_logs import storage
from ghost_logs.testing.episodes import write_synthetic_episode

pytestmark = pytest.mark.slow


def _upload_synthetic(tmp_path: Path, url: str, n: int, *, images: bool = False, steps: int = 12) -> list[str]:
    out = []
    for i in range(n):
        p = write_synthetic_episode(tmp_path / f"syn{i}.mcap", num_steps=steps, seed=i, task="mug-in-bin",
                                    with_images=images)
        out.append(f"{url}/episodes/syn{i}.mcap")
        storage.publish(Path(p), out[-1])
    return out


# A tiny diffusion policy (48x64 frames) that trains a few steps in seconds
TINY_DP = {"image_size": [48, 64], "cameras": ["left"], "feature_dim": 8, "num_kp": 4,
           "encoder_width": 8, "down_dims": [16, 32], "step_embed_dim": 16, "num_inference_steps": 2, "batch_size": 4,
           "warmup_steps": 1}


def _sets(over: dict) -> list[str]:
    return [a for k, v in over.items() for a in ("--set", f"{k}={json.dumps(v)}")]


def test_record_index_split_train_eval_export_on_s3(bucket_url: str, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """The whole pipeline against s3:// URLs: record, index, split, train from the remote split,
    evaluate into the remote workspace, re-index (the rollout is found there), export."""
    import duckdb
    import polars as pl

    from ghost_logs.catalog.catalog import Catalog
    from ghost_logs.catalog.export import export_parquet
    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.catalog.splits import check_split, create_split
    from ghost_logs.cli.main import main
    from ghost_logs.log.reader import EpisodeReader
    from ghost_logs.workspace import Workspace
    from sim.config import EpisodeConfig, SceneConfig
    from sim.record import RecordJob, record_episodes

    urls = record_episodes(RecordJob("mug-in-bin", "robot", 2, 3, bucket_url,
                                     config=EpisodeConfig(scene=SceneConfig(width=64, height=48))), progress=False)
    assert all(u.startswith(bucket_url + "/episodes/") for u in urls)
    demos = list(urls)
    urls += _upload_synthetic(tmp_path, bucket_url, 2)
    report = index_workspace(bucket_url)
    assert sorted(report.added) == sorted(urls) and not report.invalid
    with Catalog(bucket_url) as cat:
        rows = cat.episodes("true", columns=["path", "sha256", "num_steps"]).sort("path")
    for path, sha, steps in rows.iter_rows():  # the catalog's hash is of the bytes on the server
        assert sha == storage.sha256_of(path)
        with EpisodeReader(path) as r:
            assert r.num_steps == steps
    again = index_workspace(bucket_url)
    assert (again.files_read, again.hashed, again.unchanged) == (0, 0, len(urls))

    split = create_split(bucket_url, "all", "true", val_frac=0.34)
    assert {e["path"] for e in split.episodes} == set(urls)
    assert check_split(bucket_url, "all", full=True).ok
    create_split(bucket_url, "demos", f"path IN ({', '.join(repr(u) for u in demos)})", val_frac=0.0, seed=0)

    ws = Workspace.of(bucket_url)
    with Catalog(bucket_url) as cat:  # the storage is under test, not the instruction encoder: stored embeddings
        texts = set(cat.episodes("true", columns=["instruction"])["instruction"].to_list())
    ws.cache_dir.mkdir(parents=True, exist_ok=True)
    (ws.cache_dir / "instructions-minilm.json").write_text(json.dumps({t: [0.0] * 384 for t in texts}))
    # (the split has no val part: validation is not under test here)
    assert main(["train", "dp", "--split", "demos", "-w", bucket_url, "--steps", "3", "-q", *_sets(TINY_DP)]) == 0
    (run,) = ws.runs()  # the run folder is local: the workspace's cache folder
    assert sorted(run.checkpoints()) == [3] and run.root.is_relative_to(storage.cache_dir(bucket_url))
    frames = {p.parent.parent.name for p in ws.frame_cache_dir.glob("*/*/done.json")}
    assert frames == {e["sha256"][:24] for e in split.episodes if e["path"] in demos}  # cached from the bucket
    uploaded = storage.list_files(f"{bucket_url}/runs/{run.run_id}", "")  # ... and uploaded when finished
    assert {u.rsplit(f"/{run.run_id}/", 1)[1] for u in uploaded} >= {"config.json", "metrics.parquet",
                                                                    "checkpoints/step_3.pt"}
    slim = f"{bucket_url}/handout/dp-slim"  # `ghost runs export` to a prefix: every file listed in SHA256SUMS
    assert main(["runs", "export", run.run_id, slim, "-w", bucket_url]) == 0
    fs, _ = storage.filesystem(slim)
    sums = dict(reversed(line.split("  ")) for line in fs.cat(f"{slim}/SHA256SUMS").decode().splitlines())
    assert "checkpoints/step_3.pt" in sums and "config.json" in sums
    assert all(hashlib.sha256(fs.cat(f"{slim}/{name}")).hexdigest() == d for name, d in sums.items())
    assert main(["runs", "export", run.run_id, slim, "-w", bucket_url]) == 2  # taken: refused in one line
    local_ck = run.checkpoint_path(3).read_bytes()
    shutil.rmtree(run.root)  # another machine: it has the bucket, not this cache folder
    capsys.readouterr()
    assert main(["eval", "--method", "dp", "--run", run.run_id, "--task", "mug-in-bin", "--trials", "1", "--seed", "5",
                 "--max-steps", "10", "--width", "48", "--height", "36", "-w", bucket_url, "-q"]) == 0
    rollouts = storage.list_files(f"{bucket_url}/episodes/rollouts", ".mcap")
    assert len(rollouts) == 1 and not list(ws.rollouts_dir.rglob("*.mcap"))  # uploaded, local copy dropped
    assert run.checkpoint_path(3).read_bytes() == local_ck  # the run came back from the bucket
    with Catalog(bucket_url) as cat:  # the eval's own index found it on the server
        kinds = dict(cat.episodes("true", columns=["path", "kind"]).iter_rows())
    assert kinds[next(iter(rollouts))] == "rollout"
    assert main(["eval", "--method", "dp", "--run", run.run_id, "--task", "mug-in-bin", "--trials", "1", "--seed", "5",
                 "--max-steps", "10", "--width", "48", "--height", "36", "-w", bucket_url, "-q"]) == 0
    assert "1 resumed" in capsys.readouterr().out  # found on the server, not run again

    out = f"{bucket_url}/export"
    counts = export_parquet(bucket_url, out, partition_by="task")
    fs, _ = storage.filesystem(out)
    con = duckdb.connect()
    con.register_filesystem(fs)
    got = con.execute(f"SELECT count(*), count(DISTINCT kind) FROM read_parquet('{out}/episodes/**/*.parquet', "
                      "hive_partitioning = true)").fetchone()
    assert got == (counts["episodes"], 2) and counts["episodes"] == len(urls) + 1
    with fs.open(fs.glob(f"{out}/steps/**/*.parquet")[0], "rb") as f:
        steps = pl.read_parquet(f)
    assert steps.height > 0


def test_random_step_reads_about_its_chunks(bucket_url: str, tmp_path: Path) -> None:
    from mcap.reader import make_reader

    from ghost_logs.log.reader import EpisodeReader

    url = _upload_synthetic(tmp_path, bucket_url, 1, images=True, steps=30)[0]
    with open(tmp_path / "syn0.mcap", "rb") as f:  # the chunk index, by the mcap library
        chunks = make_reader(f).get_summary().chunk_indexes
    rng = np.random.default_rng(0)
    with EpisodeReader(url) as r:
        for k in rng.choice(r.num_steps, 3, replace=False):
            t = int(r.step_times_ns[k])
            held = sum(c.chunk_length for c in chunks if c.message_start_time <= t <= c.message_end_time)
            before = r.bytes_fetched
            local = EpisodeReader(tmp_path / "syn0.mcap").step(int(k))
            step = r.step(int(k))
            assert r.bytes_fetched - before <= 1.5 * held
            np.testing.assert_array_equal(step.keypoints, local.keypoints)
            assert all(np.array_equal(step.color[c], local.color[c]) for c in local.color)


def _summary_bytes(local: Path) -> int:
    """The summary section's size (summary start .. end of file), from the MCAP footer as the
    spec lays it out: the record before the 8-byte closing magic ends with summary_start (u64),
    summary_offset_start (u64) and a crc (u32)."""
    data = local.read_bytes()
    return len(data) - struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]


def test_indexing_a_remote_episode_reads_its_summary_and_little_else(bucket_url: str, tmp_path: Path,
                                                                    server_log, bytes_read: list[int]) -> None:
    from ghost_logs.catalog.indexer import index_workspace

    (url,) = _upload_synthetic(tmp_path, bucket_url, 1, images=True, steps=30)
    local = tmp_path / "syn0.mcap"
    server_log.requests.clear()
    report = index_workspace(bucket_url)
    assert report.added == [url] and not report.invalid
    assert len(server_log.objects("GET")) == len(bytes_read) > 0  # every body the server sent is counted
    assert sum(bytes_read) <= _summary_bytes(local) + (64 << 10) < local.stat().st_size // 4
    assert len(server_log.listings()) == 1


def test_warm_reindex_of_remote_episodes_is_one_listing(bucket_url: str, tmp_path: Path, server_log) -> None:
    from ghost_logs.catalog.indexer import index_workspace

    n = 20
    _upload_synthetic(tmp_path, bucket_url, n, steps=5)
    index_workspace(bucket_url)
    server_log.requests.clear()
    again = index_workspace(bucket_url)
    assert (again.unchanged, again.files_read) == (n, 0)
    assert len(server_log.listings()) == 1 and len(server_log.requests) == 1, server_log.requests


def test_frame_cache_fills_from_a_remote_episode_as_from_the_file(bucket_url: str, tmp_path: Path) -> None:
    from training.frame_cache import load_cached

    (url,) = _upload_synthetic(tmp_path, bucket_url, 1, images=True, steps=12)
    sha = storage.sha256_of(tmp_path / "syn0.mcap")
    remote = load_cached(tmp_path / "remote-cache", url, sha, (24, 32), ("left", "right"))
    local = load_cached(tmp_path / "local-cache", tmp_path / "syn0.mcap", sha, (24, 32), ("left", "right"))
    for cam in ("left", "right"):
        assert np.array_equal(remote.rgb[cam], local.rgb[cam]) and np.array_equal(remote.poses[cam], local.poses[cam])
    assert np.array_equal(remote.keypoints, local.keypoints)


def test_upload_cut_off_leaves_no_object_and_keeps_the_local_file(s3, bucket_url: str, tmp_path: Path) -> None:
    from fsspec.callbacks import Callback

    local = tmp_path / "big.mcap"
    local.write_bytes(np.random.default_rng(0).bytes(11 << 20))  # > 2 x 5 MiB: a multipart upload
    url = f"{bucket_url}/episodes/big.mcap"

    class StopServer(Callback):
        def relative_update(self, inc: int = 1) -> None:
            if s3.running:
                s3.stop()  # once part of the upload arrived

    try:
        with pytest.raises(storage.StorageError) as err:
            storage.publish(local, url, callback=StopServer(), part_bytes=5 << 20)
    finally:
        s3.start()
    assert "\n" not in str(err.value) and url in str(err.value) and str(local) in str(err.value)
    assert storage.stat(url) is None and local.is_file()
    fs, path = storage.filesystem(url)
    bucket, key = path.split("/", 1)
    storage.publish(local, url)  # the next upload of the key aborts what the cut-off one left
    assert storage.stat(url).size_bytes == local.stat().st_size
    assert not [u for u in fs.list_multipart_uploads(bucket) if u["Key"] == key]


def test_split_check_names_an_episode_damaged_after_indexing(bucket_url: str, tmp_path: Path) -> None:
    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.catalog.splits import check_split, create_split

    urls = _upload_synthetic(tmp_path, bucket_url, 2)
    index_workspace(bucket_url)
    create_split(bucket_url, "s", "true", val_frac=0.5)
    damaged = bytearray((tmp_path / "syn1.mcap").read_bytes())
    damaged[len(damaged) // 2] ^= 0xFF
    (tmp_path / "bad.mcap").write_bytes(bytes(damaged))
    storage.publish(tmp_path / "bad.mcap", urls[1])
    check = check_split(bucket_url, "s")
    assert not check.ok and [p for p, _ in check.changed] == [urls[1]]
    assert urls[1] in check.summary()


def test_cli_commands_take_s3_urls(bucket_url: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from ghost_logs.cli.main import main

    urls = _upload_synthetic(tmp_path, bucket_url, 2)
    assert main(["index", "-w", bucket_url, "-q"]) == 0
    assert main(["split", "create", "cli", "--where", "true", "-w", bucket_url, "-q"]) == 0
    assert main(["split", "check", "cli", "-w", bucket_url]) == 0
    assert main(["logs", "check", f"{bucket_url}/episodes"]) == 0
    assert main(["logs", "info", urls[0]]) == 0
    out = capsys.readouterr().out
    assert f"{urls[1]}: ok" in out and urls[0] in out
    cut = (tmp_path / "syn1.mcap").read_bytes()[:-100]  # a truncated upload from another tool
    (tmp_path / "cut.mcap").write_bytes(cut)
    storage.publish(tmp_path / "cut.mcap", urls[1])
    assert main(["logs", "check", urls[1]]) != 0
    assert main(["split", "check", "cli", "-w", bucket_url]) != 0
    assert urls[1] in capsys.readouterr().out
