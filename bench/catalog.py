"""Catalog benchmarks: ``python -m bench.catalog [--episodes 200] [--catalog-rows 100000]``.

Prints timings and ratios (never asserts on them):

1. indexing: time per episode of a fresh ``ghost index`` vs hashing the file and vs reading only
   its summary and small topics with ``mcap`` directly (raw, and CDR-decoded), the re-index of an
   unchanged workspace, an incremental run that adds files, and the cost of the catalog swap copy;
2. split queries over a synthetic catalog of ``--catalog-rows`` episodes: the predicate a split
   runs, and ``create_split`` end to end (query, assignment, header and Parquet body on disk).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from ghost_logs.log import messages as m
from ghost_logs.workspace import Workspace

SMALL_TOPICS = [m.TOPIC_KEYPOINTS, m.TOPIC_ACTION, m.TOPIC_SUBGOALS, m.TOPIC_EVENTS, m.TOPIC_GOAL, m.TOPIC_TF_STATIC]


def _per(seconds: float, n: int) -> str:
    return f"{1e3 * seconds / max(n, 1):8.2f} ms/episode"


def read_small_topics_directly(path: Path, decode: bool) -> int:
    """What the indexer cannot avoid: summary, metadata, attachments index, small-topic chunks."""
    n = 0
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        cams = [c.topic for c in summary.channels.values() if c.topic.endswith("/camera_info")]
        list(r.iter_metadata())
        list(r.iter_attachments())
        for schema, _channel, message in r.iter_messages(topics=SMALL_TOPICS + cams):
            if decode:
                m.deserialize(message.data, schema.name)
            n += 1
    return n


def bench_index(num_episodes: int, steps: int, add: int, image_size: tuple[int, int] = (64, 48)) -> None:
    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.catalog.rows import sha256_file
    from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode

    cams = default_cameras(*image_size)

    root = Path(tempfile.mkdtemp(prefix="ghost-bench-index-"))
    try:
        eps = Workspace(root).episodes_dir
        eps.mkdir()
        t = time.perf_counter()
        for i in range(num_episodes):
            write_synthetic_episode(eps / f"ep{i:05d}.mcap", num_steps=steps, seed=i, task=("a", "b", "c")[i % 3],
                                    cameras=cams)
        t_write = time.perf_counter() - t
        files = sorted(eps.glob("*.mcap"))
        mb = sum(p.stat().st_size for p in files) / 1e6
        print(f"== index: {num_episodes} synthetic episodes x {steps} steps, 2 cameras {image_size[0]}x{image_size[1]} with images, "
              f"{mb:.1f} MB ({mb / num_episodes:.2f} MB/episode; written in {t_write:.1f} s)")

        t = time.perf_counter()
        for p in files:
            sha256_file(p)
        t_hash = time.perf_counter() - t
        t = time.perf_counter()
        for p in files:
            read_small_topics_directly(p, decode=False)
        t_raw = time.perf_counter() - t
        t = time.perf_counter()
        for p in files:
            read_small_topics_directly(p, decode=True)
        t_dec = time.perf_counter() - t

        t = time.perf_counter()
        rep = index_workspace(root, jobs=1)
        t_full = time.perf_counter() - t
        assert len(rep.added) == num_episodes and not rep.invalid
        t = time.perf_counter()
        index_workspace(root, full=True, jobs=os.cpu_count())
        t_full_par = time.perf_counter() - t

        t = time.perf_counter()
        rep2 = index_workspace(root)
        t_again = time.perf_counter() - t
        assert rep2.files_read == 0 and rep2.hashed == 0

        incremental = []
        for k in (max(add // 4, 1), add):  # two sizes: fixed cost + per-file cost
            for i in range(k):
                write_synthetic_episode(eps / f"new{k}-{i:05d}.mcap", num_steps=steps, seed=10_000 * k + i,
                                        cameras=cams)
            t = time.perf_counter()
            rep3 = index_workspace(root, jobs=1)
            incremental.append((k, time.perf_counter() - t))
            assert rep3.files_read == k
        (k1, t1), (k2, t2) = incremental
        per_file = (t2 - t1) / (k2 - k1)
        fixed = t1 - k1 * per_file

        cat = Workspace(root).catalog_path
        t = time.perf_counter()
        shutil.copyfile(cat, root / "copy.duckdb")
        t_copy = time.perf_counter() - t

        print(f"  sha256 of the whole file               {_per(t_hash, num_episodes)}")
        print(f"  mcap: summary + small topics, raw      {_per(t_raw, num_episodes)}")
        print(f"  mcap: summary + small topics, decoded  {_per(t_dec, num_episodes)}")
        print(f"  ghost index, fresh, 1 process           {_per(t_full, num_episodes)}   total {t_full:.2f} s")
        print(f"    ratio index / (hash + decoded read)  {t_full / (t_hash + t_dec):8.2f}x")
        print(f"    ratio index / decoded read           {t_full / t_dec:8.2f}x")
        print(f"  ghost index --full, jobs=CPUs            {_per(t_full_par, num_episodes)}   total {t_full_par:.2f} s "
              f"(speed-up {t_full / t_full_par:.2f}x)")
        print(f"  ghost index, nothing changed           total {1e3 * t_again:.0f} ms for {num_episodes} episodes "
              f"(0 files opened)")
        for k, tk in incremental:
            print(f"  ghost index, {k:3d} new files            total {tk:.2f} s")
        print(f"    fit: {1e3 * fixed:.0f} ms fixed + {1e3 * per_file:.2f} ms per new file "
              f"(ratio per new file / fresh per episode {per_file / (t_full / num_episodes):.2f}x)")
        print(f"  catalog swap copy: {cat.stat().st_size / 1e6:.1f} MB in {1e3 * t_copy:.1f} ms")
    finally:
        shutil.rmtree(root, ignore_errors=True)


def index_vs_stat(root: Path, num_episodes: int, repeats: int, steps: int = 45) -> dict[str, float]:
    """``ghost index`` of ``num_episodes`` synthetic episodes (64x48 images): fresh (ms per
    episode), and a no-change re-index (ms in all) interleaved with ``os.stat`` of the same files
    (ms per file), with its parts (the walk of ``episodes/``; the state check against the catalog's
    state file) and with the catalog read the full path makes (DuckDB open, state, step check; ms
    in all, what the state file saves); medians over ``repeats``."""
    from ghost_logs.catalog import index_state
    from ghost_logs.catalog.indexer import _known_state, _split_files, index_workspace
    from ghost_logs.catalog.runs_index import runs_fingerprint
    from ghost_logs.catalog.scan import scan_episodes
    from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode

    ws = Workspace(root)
    ws.episodes_dir.mkdir(parents=True)
    cams = default_cameras(64, 48)
    for i in range(num_episodes):
        write_synthetic_episode(ws.episodes_dir / f"ep{i:05d}.mcap", num_steps=steps, seed=i, task=("a", "b", "c")[i % 3],
                                cameras=cams)
    files = sorted(ws.episodes_dir.glob("*.mcap"))
    t = time.perf_counter()
    rep = index_workspace(root, jobs=1)
    fresh = time.perf_counter() - t
    assert len(rep.added) == num_episodes and not rep.invalid, rep
    times: dict[str, list[float]] = {"again": [], "stat": [], "walk": [], "check": [], "duckdb": []}
    for _ in range(repeats):
        t = time.perf_counter()
        assert not index_workspace(root).wrote
        times["again"].append(time.perf_counter() - t)
        t = time.perf_counter()
        for f in files:
            os.stat(f)
        times["stat"].append(time.perf_counter() - t)
        t = time.perf_counter()
        scan = scan_episodes(ws)
        times["walk"].append(time.perf_counter() - t)
        t = time.perf_counter()
        splits = {n: (sz, mt) for n, (_, sz, mt) in _split_files(ws).items()}
        assert index_state.unchanged(ws, scan, splits, runs_fingerprint(ws)) is not None
        times["check"].append(time.perf_counter() - t)
        t = time.perf_counter()
        _known_state(ws.catalog_path)  # the full path's DuckDB part: open, read the state, check steps
        times["duckdb"].append(time.perf_counter() - t)
    med = {k: 1e3 * statistics.median(v) for k, v in times.items()}
    return {"fresh_ms": 1e3 * fresh / num_episodes, "again_ms": med["again"], "stat_ms": med["stat"] / num_episodes,
            "walk_ms": med["walk"], "check_ms": med["check"], "duckdb_ms": med["duckdb"]}


SPLIT_WHERE = "kind <> 'human' AND task IN ($a, $b) AND success AND num_steps BETWEEN $lo AND $hi"
SPLIT_PARAMS = {"a": "mug-in-bin", "b": "plate-in-bin", "lo": 100, "hi": 300}


def split_vs_predicate(root: Path, rows: int, repeats: int) -> dict[str, float]:
    """``create_split`` end to end (query, assignment, manifest on disk) on a synthetic catalog of
    ``rows`` episodes, interleaved with the predicate alone (DuckDB -> frame) and with the manifest
    write alone; medians, ms."""
    from ghost_logs.catalog.catalog import Catalog
    from ghost_logs.catalog.split_manifest import write_manifest
    from ghost_logs.catalog.splits import _split_columns, create_split
    from ghost_logs.testing.catalog import synthetic_catalog

    synthetic_catalog(root, rows, seed=0)
    pred = f"status = 'ok' AND ({SPLIT_WHERE})"
    create, query, write, made = [], [], [], []
    cols = _split_columns("task")  # what create_split fetches (the default stratify column)
    with Catalog(root) as cat:
        cat.episodes(pred, SPLIT_PARAMS, columns=cols)  # warm-up: opening, first plan
        for i in range(repeats):
            t = time.perf_counter()
            made.append(create_split(root, f"bench{i}", SPLIT_WHERE, SPLIT_PARAMS, catalog=cat, check_files=False))
            create.append(time.perf_counter() - t)
            t = time.perf_counter()
            df = cat.episodes(pred, SPLIT_PARAMS, columns=cols)
            query.append(time.perf_counter() - t)
            t = time.perf_counter()  # the write alone: Parquet encode, hashes, two atomic writes
            write_manifest(made[-1].path.with_name(f"w{i}.json"), made[-1].header, made[-1].frame)
            write.append(time.perf_counter() - t)
    return {"create_ms": 1e3 * statistics.median(create), "predicate_ms": 1e3 * statistics.median(query),
            "write_ms": 1e3 * statistics.median(write), "manifest_mb": manifest_bytes(made[-1]) / 1e6,
            "selected": float(df.height)}


def manifest_bytes(split: Any) -> int:
    """Bytes on disk of a split: its header and its body."""
    return split.path.stat().st_size + split.path.with_name(split.header["body"]["file"]).stat().st_size


def bench_split_query(rows: int, repeats: int) -> None:
    from ghost_logs.catalog.catalog import Catalog
    from ghost_logs.catalog.splits import _split_columns, create_split
    from ghost_logs.testing.catalog import synthetic_catalog

    root = Path(tempfile.mkdtemp(prefix="ghost-bench-split-"))
    try:
        t = time.perf_counter()
        synthetic_catalog(root, rows, seed=0)
        t_make = time.perf_counter() - t
        size = Workspace(root).catalog_path.stat().st_size / 1e6
        print(f"== split query: synthetic catalog of {rows} episodes ({size:.1f} MB, built in {t_make:.1f} s)")
        pred = "status = 'ok' AND (kind <> 'human' AND task IN ($a, $b) AND success AND num_steps BETWEEN $lo AND $hi)"
        params = {"a": "mug-in-bin", "b": "plate-in-bin", "lo": 100, "hi": 300}
        cols = _split_columns("task")
        with Catalog(root) as cat:
            t = time.perf_counter()
            df = cat.episodes(pred, params, columns=cols)
            t_first = time.perf_counter() - t
            times = []
            for _ in range(repeats):
                t = time.perf_counter()
                cat.episodes(pred, params, columns=cols)
                times.append(time.perf_counter() - t)
            t = time.perf_counter()
            s = create_split(root, "bench", "kind <> 'human' AND task IN ($a, $b) AND success AND num_steps BETWEEN $lo AND $hi",
                             params, catalog=cat, check_files=False)  # synthetic rows: no files
            t_create = time.perf_counter() - t
        print(f"  predicate -> Polars frame: {df.height} rows; first {1e3 * t_first:.1f} ms (includes opening), "
              f"median {1e3 * statistics.median(times):.1f} ms, min {1e3 * min(times):.1f} ms over {repeats}")
        print(f"    ratio median / 200 ms budget         {statistics.median(times) / 0.2:8.2f}")
        print(f"  create_split end to end ({s.header['counts']['total']} episodes, header + body "
              f"{manifest_bytes(s) / 1e6:.1f} MB): {1e3 * t_create:.0f} ms")
        print(f"    ratio / 200 ms budget                {t_create / 0.2:8.2f}")
    finally:
        shutil.rmtree(root, ignore_errors=True)


def bench_steps_scale(rows: int, steps_per_episode: int, repeats: int) -> None:
    from ghost_logs.catalog.catalog import Catalog
    from ghost_logs.catalog.steps import steps_dir
    from ghost_logs.testing.catalog import synthetic_catalog

    root = Path(tempfile.mkdtemp(prefix="ghost-bench-steps-"))
    try:
        t = time.perf_counter()
        ws = synthetic_catalog(root, rows, seed=0, steps_per_episode=steps_per_episode)
        t_make = time.perf_counter() - t
        main_mb = ws.catalog_path.stat().st_size / 1e6
        steps_mb = sum(p.stat().st_size for p in steps_dir(ws.catalog_path).glob("*.duckdb")) / 1e6
        t = time.perf_counter()
        shutil.copyfile(ws.catalog_path, root / "copy.duckdb")
        t_copy = time.perf_counter() - t
        n_steps = rows * steps_per_episode
        print(f"== steps at scale: {rows} episodes x {steps_per_episode} steps = {n_steps / 1e6:.0f} M step rows "
              f"(random values; built in {t_make:.1f} s)")
        print(f"  main catalog file (copied per index run) {main_mb:8.1f} MB, copy {1e3 * t_copy:.0f} ms")
        print(f"  step generations (never copied)           {steps_mb:8.1f} MB ({1e6 * steps_mb / n_steps:.0f} B/step row)")
        with Catalog(ws) as cat:
            ids = cat.episodes(columns=["episode_id"], limit=repeats)["episode_id"].to_list()
            times = []
            for e in ids:
                t = time.perf_counter()
                df = cat.steps("episode_id = $e", {"e": e})
                times.append(time.perf_counter() - t)
            assert df.height == steps_per_episode
            t = time.perf_counter()
            agg = cat.episodes("episode_id IN (SELECT episode_id FROM steps WHERE step = 0 AND gripper_opening_m > $g)",
                               {"g": 0.07}, columns=["episode_id"])
            t_agg = time.perf_counter() - t
        print(f"  steps of one episode through the view     median {1e3 * statistics.median(times):.1f} ms "
              f"over {len(times)} episodes")
        print(f"  episodes filtered by a steps sub-query     {1e3 * t_agg:.0f} ms ({agg.height} episodes)")
    finally:
        shutil.rmtree(root, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--steps", type=int, default=45)
    ap.add_argument("--add", type=int, default=20, help="new files for the incremental run")
    ap.add_argument("--image-size", default="64x48", help="WxH of the synthetic cameras (file size)")
    ap.add_argument("--catalog-rows", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--skip-index", action="store_true")
    ap.add_argument("--skip-split", action="store_true")
    ap.add_argument("--scale-episodes", type=int, default=20_000, help="episodes of the steps-at-scale catalog (0: skip)")
    ap.add_argument("--scale-steps", type=int, default=200, help="steps per episode of that catalog")
    args = ap.parse_args(argv)
    if not args.skip_index:
        w, h = (int(v) for v in args.image_size.split("x"))
        bench_index(args.episodes, args.steps, args.add, (w, h))
    if not args.skip_split:
        bench_split_query(args.catalog_rows, args.repeats)
    if args.scale_episodes:
        bench_steps_scale(args.scale_episodes, args.scale_steps, args.repeats)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
