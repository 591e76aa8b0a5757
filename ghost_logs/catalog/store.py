"""The write side of ``ghost index``: the writer lock, the copy-and-swap of ``catalog.duckdb``, its
step generations, and the collection of what killed runs left behind.

Readers never see a write in progress: changes are applied to a copy
(``.catalog.duckdb.tmp-<pid>-<id>``) in one transaction per batch of files, checkpointed, and the
copy atomically replaces ``catalog.duckdb`` (``os.replace``, then the folder is fsynced). A run
killed at any moment leaves the old catalog in place; its temp copy and any generation file it
created are collected by the next run (:func:`collect_leftovers`, under the writer lock, so no
live run owns them).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import json
import os
import shutil
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import duckdb
import polars as pl

from ghost_logs.catalog.rows import EpisodeRows, FileStat, frame
from ghost_logs.catalog.runs_index import FINGERPRINT_KEY, refresh_runs
from ghost_logs.catalog.scan import SIDECAR_TMP_GLOB
from ghost_logs.catalog.schema import DDL, EPISODE_TABLES, INDEXES, MAIN_EPISODE_TABLES, SCHEMA_VERSION
from ghost_logs.catalog.split_manifest import read_manifest
from ghost_logs.catalog.steps import (
    MAX_GARBAGE_FRACTION,
    MAX_GENERATIONS,
    create_generation,
    generations,
    literal,
    steps_dir,
)
from ghost_logs.errors import CatalogError
from ghost_logs.workspace import Workspace, contained

BATCH_FILES = 128  # files per write transaction: bounded memory, one transaction per file group
TMP_PREFIX = ".catalog.duckdb.tmp-"
# An annotation sidecar's temp file older than this belongs to a killed `ghost annotate`.
STALE_SIDECAR_TMP_S = 60.0
_PID_WIDTH = 20  # the lock file's pid field


def collect_leftovers(ws: Workspace, live_generations: set[str] | None,
                      sidecar_temps: list[Path] | None = None) -> list[str]:
    """Delete temp catalogs and unlisted step generations of killed runs; returns what went.

    ``live_generations``: generation files the current catalog lists (None: no usable catalog, so
    every generation file is an orphan); ``sidecar_temps``: the annotation temp files under
    ``episodes/`` when a walk already found them (:mod:`ghost_logs.catalog.scan`). Call only under
    the writer lock."""
    gone: list[str] = []
    for p in ws.root.glob(f"{TMP_PREFIX}*"):
        p.unlink(missing_ok=True)
        gone.append(p.name)
    folder = steps_dir(ws.catalog_path)
    for f in folder.glob("steps-*.duckdb*") if folder.is_dir() else []:
        if live_generations is None or f.name.removesuffix(".wal") not in live_generations:
            f.unlink(missing_ok=True)
            gone.append(f"{folder.name}/{f.name}")
    now = time.time()
    if sidecar_temps is None:
        sidecar_temps = list(ws.episodes_dir.rglob(SIDECAR_TMP_GLOB)) if ws.episodes_dir.is_dir() else []
    for p in sidecar_temps:
        with contextlib.suppress(OSError, CatalogError):  # one outside the workspace (a linked folder) stays
            contained(ws, p, "temp file")
            if now - p.stat().st_mtime > STALE_SIDECAR_TMP_S:
                p.unlink()
                gone.append(ws.key(p))
    return gone


@contextlib.contextmanager
def writer_lock(ws: Workspace, wait_s: float) -> Iterator[None]:
    """Exclusive lock on ``catalog.lock``; waits up to ``wait_s`` seconds for another writer.

    First checks that every file an index run writes or deletes (lock, catalog, step folder)
    resolves inside the workspace: a ``catalog.lock`` linked elsewhere would be truncated."""
    ws.root.mkdir(parents=True, exist_ok=True)
    for path, what in ((ws.lock_path, "catalog lock"), (ws.catalog_path, "catalog"),
                       (steps_dir(ws.catalog_path), "catalog step folder")):
        contained(ws, path, what)
    fd = os.open(ws.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
                    raise CatalogError(
                        f"{ws.lock_path}: another `ghost index` (pid {holder}) is writing this catalog; waited "
                        f"{wait_s:.0f} s. Run again when it finishes, or pass a longer --wait"
                    ) from None
                time.sleep(0.05)
        # the holder's pid, space-padded to a fixed width (no truncate: that cost milliseconds a run)
        os.pwrite(fd, f"{os.getpid():<{_PID_WIDTH}d}".encode(), 0)
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the flock


def _owned_episode_id(row: dict[str, Any] | None) -> str | None:
    """The episode id whose child rows belong to this episodes row (none for duplicates/invalid)."""
    if row is None or row["status"] == "invalid" or row["duplicate_of"] is not None:
        return None
    return row["episode_id"]


def write_catalog(
    ws: Workspace,
    rebuild: bool,
    known: dict[str, dict[str, Any]],
    results: list[EpisodeRows],
    touched: list[FileStat],
    removed: list[str],
    splits_now: dict[str, tuple[Path, int, int]],
    now: _dt.datetime,
    runs_fp: str = "",
) -> None:
    """Apply the changes to a copy of the catalog and swap it in atomically (module docstring)."""
    tmp = ws.root / f"{TMP_PREFIX}{os.getpid()}-{uuid.uuid4().hex[:8]}"
    folder = steps_dir(ws.catalog_path)
    created: list[Path] = []  # generation files of this run: deleted again if the run fails
    for p in (tmp, Path(f"{tmp}.wal")):
        p.unlink(missing_ok=True)
    try:
        if not rebuild:
            shutil.copyfile(ws.catalog_path, tmp)  # the main file only: steps live in generations
        con = duckdb.connect(str(tmp))
        try:
            keep = _apply_changes(con, ws, rebuild, known, results, touched, removed, splits_now, now, created, runs_fp)
            con.execute("CHECKPOINT")
        finally:
            con.close()
        os.replace(tmp, ws.catalog_path)
        dir_fd = os.open(ws.root, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
        created.clear()
        # Only now may old generations go: the swapped-in catalog no longer lists them, and a reader
        # that still has them attached keeps reading its open inode.
        for f in folder.glob("steps-*.duckdb*") if folder.is_dir() else []:
            if f.name.removesuffix(".wal") not in keep:
                f.unlink(missing_ok=True)
    finally:
        for p in (tmp, Path(f"{tmp}.wal"), *created, *(Path(f"{c}.wal") for c in created)):
            p.unlink(missing_ok=True)


def _apply_changes(con: duckdb.DuckDBPyConnection, ws: Workspace, rebuild: bool, known: dict[str, dict[str, Any]],
                   results: list[EpisodeRows], touched: list[FileStat], removed: list[str],
                   splits_now: dict[str, tuple[Path, int, int]], now: _dt.datetime, created: list[Path],
                   runs_fp: str = "") -> set[str]:
    """Apply one run's changes to the temp copy; returns the generation files it lists."""
    folder = steps_dir(ws.catalog_path)
    if rebuild:
        for ddl in DDL.values():
            con.execute(ddl)
        for ddl in INDEXES:
            con.execute(ddl)
    gen = max((g for g, _ in generations(con)), default=0) + 1
    has_steps = any(r.num_steps for r in results)
    gen_name = f"steps-{gen:06d}-{uuid.uuid4().hex[:8]}.duckdb"
    if has_steps:
        created.append(folder / gen_name)
        create_generation(con, folder / gen_name, "newgen")
    meta = {"schema_version": str(SCHEMA_VERSION), "software_version": _software_version(),
            "updated_at": now.isoformat(timespec="seconds"), FINGERPRINT_KEY: runs_fp}
    con.execute("BEGIN")
    con.execute("DELETE FROM catalog_meta")
    con.executemany("INSERT INTO catalog_meta VALUES (?, ?)", list(meta.items()))
    _delete_paths(con, removed, known)
    for fs in touched:
        con.execute("UPDATE episodes SET size_bytes = ?, mtime_ns = ?, indexed_at = ? WHERE path = ?",
                    [fs.size_bytes, fs.mtime_ns, now, fs.key])
    _refresh_splits(con, ws, splits_now)
    con.execute("COMMIT")
    step_rows = 0
    for start in range(0, len(results), BATCH_FILES):
        batch = results[start : start + BATCH_FILES]
        # DuckDB writes one database per transaction: the generation's rows first (invisible
        # until the main file lists them), then the batch's main rows in one transaction.
        step_rows += _insert_steps(con, batch)
        con.execute("BEGIN")
        _delete_paths(con, [r.episode["path"] for r in batch], known)
        _insert(con, batch, gen)
        con.execute("COMMIT")
    con.execute("BEGIN")
    refresh_runs(con, ws)  # training runs and offline goal evaluations, after the episode rows
    con.execute("COMMIT")
    if has_steps:
        con.execute("CHECKPOINT newgen")
        con.execute("DETACH newgen")
        con.execute("INSERT INTO step_generations VALUES (?, ?, ?, ?)", [gen, gen_name, step_rows, now])
    _maintain_generations(con, steps_dir(ws.catalog_path), gen, now, created)
    return {name for _, name in generations(con)}


def _maintain_generations(con: duckdb.DuckDBPyConnection, folder: Path, gen: int, now: _dt.datetime,
                          created: list[Path]) -> None:
    # A generation nobody points to any more is dropped; many or mostly-garbage ones are merged.
    con.execute("DELETE FROM step_generations WHERE generation NOT IN (SELECT generation FROM steps_location)")
    total, live = con.execute(
        "SELECT (SELECT coalesce(sum(num_rows), 0) FROM step_generations), "
        "(SELECT coalesce(sum(num_rows), 0) FROM steps_location)").fetchone()
    n_gens = len(generations(con))
    if n_gens > MAX_GENERATIONS or (n_gens > 1 and total and 1 - live / total > MAX_GARBAGE_FRACTION):
        _compact(con, folder, gen + 1, now, created)


def _compact(con: duckdb.DuckDBPyConnection, folder: Path, gen: int, now: _dt.datetime, created: list[Path]) -> None:
    """Merge the live rows of every generation into one new generation (sorted by episode, step)."""
    gens = generations(con)
    name = f"steps-{gen:06d}-{uuid.uuid4().hex[:8]}.duckdb"
    created.append(folder / name)
    for g, f in gens:
        con.execute(f"ATTACH {literal(folder / f)} AS old{g} (READ_ONLY)")
    create_generation(con, folder / name, "compact")
    union = " UNION ALL ".join(f"SELECT {g} AS generation, * FROM old{g}.main.steps" for g, _ in gens)
    con.execute(
        f"INSERT INTO compact.main.steps SELECT s.* EXCLUDE (generation) FROM ({union}) s "
        "SEMI JOIN steps_location l ON s.episode_id = l.episode_id AND s.generation = l.generation "
        "ORDER BY s.episode_id, s.step"
    )
    rows = con.execute("SELECT count(*) FROM compact.main.steps").fetchone()[0]
    con.execute("CHECKPOINT compact")
    con.execute("DETACH compact")
    for g, _ in gens:
        con.execute(f"DETACH old{g}")
    con.execute("BEGIN")
    con.execute("UPDATE steps_location SET generation = ?", [gen])
    con.execute("DELETE FROM step_generations")
    con.execute("INSERT INTO step_generations VALUES (?, ?, ?, ?)", [gen, name, rows, now])
    con.execute("COMMIT")


def _delete_paths(con: duckdb.DuckDBPyConnection, keys: list[str], known: dict[str, dict[str, Any]]) -> None:
    if not keys:
        return
    ids = [e for e in (_owned_episode_id(known.get(k)) for k in keys) if e]
    con.execute("DELETE FROM episodes WHERE path IN (SELECT unnest($k))", {"k": keys})
    if ids:  # step rows are not deleted: losing the location row makes them garbage
        for table in MAIN_EPISODE_TABLES:
            con.execute(f"DELETE FROM {table} WHERE episode_id IN (SELECT unnest($e))", {"e": ids})


def _insert_steps(con: duckdb.DuckDBPyConnection, batch: list[EpisodeRows]) -> int:
    parts = [r.steps for r in batch if r.steps is not None and r.steps.height]
    if not parts:
        return 0
    df = pl.concat(parts, how="vertical")
    con.register("new_steps", df)
    con.execute("INSERT INTO newgen.main.steps BY NAME SELECT * FROM new_steps")
    con.unregister("new_steps")
    return df.height


def _insert(con: duckdb.DuckDBPyConnection, batch: list[EpisodeRows], gen: int) -> None:
    episodes = frame("episodes", [r.episode for r in batch])
    con.register("new_episodes", episodes)
    con.execute("INSERT INTO episodes BY NAME SELECT * FROM new_episodes")
    con.unregister("new_episodes")
    for table in EPISODE_TABLES:
        if table == "steps":
            continue
        rows = [row for r in batch for row in r.rows.get(table, [])]
        if not rows:
            continue
        df = frame(table, rows)
        con.register("new_rows", df)
        con.execute(f"INSERT INTO {table} BY NAME SELECT * FROM new_rows")
        con.unregister("new_rows")
    located = [(r.episode_id, gen, r.num_steps) for r in batch if r.num_steps]
    if located:
        con.executemany("INSERT INTO steps_location VALUES (?, ?, ?)", located)


def _refresh_splits(con: duckdb.DuckDBPyConnection, ws: Workspace, splits_now: dict[str, tuple[Path, int, int]]) -> None:
    """Mirror ``splits/*.json`` into the ``splits`` table (the split files stay the truth)."""
    con.execute("DELETE FROM splits")
    for name, (path, size, mtime) in splits_now.items():
        try:  # the split's own schema: a file that fails it is listed with its name and NULLs
            d = read_manifest(path).header
            row = [name, ws.key(path), size, mtime, d["created_at"], d["predicate"],
                   json.dumps(d["params"], sort_keys=True), d["seed"], d["val_frac"], d["stratify"],
                   d["counts"]["train"], d["counts"]["val"]]
        except (OSError, CatalogError):
            row = [name, ws.key(path), size, mtime, None, None, None, None, None, None, None, None]
        con.execute("INSERT INTO splits VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", row)


def _software_version() -> str:
    try:
        from ghost_logs.version import SOFTWARE_VERSION
    except ImportError:  # version.py lands with the reader/writer on main
        return "0.0.0+source"
    return SOFTWARE_VERSION
