"""``ghost index``: build or refresh ``<workspace>/catalog.duckdb`` from the episode files.

Incremental rules (docs/catalog.md):

* a known file whose size and mtime are unchanged is not opened at all;
* when size or mtime changed, the file is hashed (sha256, streamed); an unchanged hash only
  refreshes size/mtime, a changed hash re-reads the file;
* a sidecar of annotations is hashed every run (it is a few hundred bytes); a changed sidecar
  re-reads its episode;
* a file that is gone loses its rows; a new file is hashed and read.

Concurrency: writers serialize on ``catalog.lock`` (``flock``); a second ``ghost index`` waits up
to ``wait_s`` then fails clearly. Readers never see a write in progress: changes are applied to a
copy (``.catalog.duckdb.tmp-<pid>``) in one transaction per batch of files, checkpointed, and the
copy atomically replaces ``catalog.duckdb`` (``os.replace``). DuckDB lets only one *process* hold
a write handle and refuses read-only opens meanwhile, so writing in place would lock dashboards
out for the whole write; the copy costs one file copy per run that changes something, and nothing
when nothing changed.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import json
import multiprocessing
import os
import shutil
import time
import uuid
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import duckdb
import polars as pl

from ghost_logs.catalog.query import sandboxed_connect
from ghost_logs.catalog.rows import EpisodeRows, FileStat, frame, invalid_rows, read_episode_rows, sha256_file
from ghost_logs.catalog.runs_index import FINGERPRINT_KEY, refresh_runs, runs_fingerprint, stored_fingerprint
from ghost_logs.catalog.schema import DDL, EPISODE_TABLES, INDEXES, MAIN_EPISODE_TABLES, SCHEMA_VERSION
from ghost_logs.catalog.sidecars import orphaned_sidecars, sidecar_digest
from ghost_logs.catalog.steps import (
    MAX_GARBAGE_FRACTION,
    MAX_GENERATIONS,
    create_generation,
    generations,
    literal,
    steps_dir,
)
from ghost_logs.catalog.workspace import Workspace, annotations_path, find_episode_files
from ghost_logs.errors import CatalogError

HASH_THREADS = 2
BATCH_FILES = 128  # files per write transaction: bounded memory, one transaction per file group

Progress = Callable[[int, int, str], None]


@dataclass
class IndexReport:
    workspace: Path
    added: list[str] = field(default_factory=list)
    updated: list[str] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    touched: list[str] = field(default_factory=list)      # size/mtime changed, content hash did not
    unchanged: int = 0
    invalid: list[tuple[str, str]] = field(default_factory=list)   # (path, reason) of files read this run
    invalid_total: int = 0   # invalid rows in the catalog after this run (read now or earlier)
    orphaned: list[str] = field(default_factory=list)  # sidecars whose episode file is gone
    hashed: int = 0
    files_read: int = 0
    wrote: bool = False
    seconds: float = 0.0

    def summary(self) -> str:
        s = (f"indexed {self.workspace}: {len(self.added)} added, {len(self.updated)} updated, "
             f"{len(self.removed)} removed, {self.unchanged + len(self.touched)} unchanged, "
             f"{len(self.invalid)} invalid ({self.seconds:.2f} s)")
        if self.invalid_total:
            s += (f"; {self.invalid_total} invalid file(s) in the catalog: "
                  "ghost episodes --where \"status = 'invalid'\"")
        if self.orphaned:
            s += (f"; {len(self.orphaned)} sidecar(s) without their episode (renamed or deleted by hand?): "
                  f"{', '.join(self.orphaned[:5])} — move them beside their episode, or delete them; "
                  "`ghost episodes mv|rm` keeps them together")
        return s


@contextlib.contextmanager
def writer_lock(ws: Workspace, wait_s: float) -> Iterator[None]:
    """Exclusive lock on ``catalog.lock``; waits up to ``wait_s`` seconds for another writer."""
    ws.root.mkdir(parents=True, exist_ok=True)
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
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the flock


def _known_state(catalog: Path) -> tuple[dict[str, dict[str, Any]], dict[str, tuple[int, int]]] | None:
    """Current rows ``{path: episode row}`` and ``{split: (size, mtime)}``; None when a rebuild is needed."""
    if not catalog.exists():
        return None
    try:
        # Not duckdb.connect(path): the client caches instances per path, and a Catalog open in
        # this process on the replaced file would hand back its stale instance.
        con = sandboxed_connect(catalog, steps=False)
    except duckdb.Error as exc:
        raise CatalogError(f"{catalog}: cannot be opened ({exc}); delete it and run `ghost index` to rebuild") from None
    try:
        ver = con.execute("SELECT value FROM catalog_meta WHERE key = 'schema_version'").fetchone()
        if ver is None or int(ver[0]) != SCHEMA_VERSION:
            return None
        cols = ["path", "episode_id", "status", "size_bytes", "mtime_ns", "sha256", "annotations_sha256", "duplicate_of"]
        rows = con.execute(f"SELECT {', '.join(cols)} FROM episodes").fetchall()
        splits = con.execute("SELECT name, size_bytes, mtime_ns FROM splits").fetchall()
    except duckdb.Error:
        return None  # a catalog from an older layout: rebuild, it is derived data
    finally:
        con.close()
    return {r[0]: dict(zip(cols, r, strict=True)) for r in rows}, {n: (s, m) for n, s, m in splits}


def _sidecar(path: Path) -> tuple[Path | None, str | None]:
    """The annotation sidecar (if any) and one hash over all sidecars (annotations, metadata)."""
    side = annotations_path(path)
    return (side if side.is_file() else None), sidecar_digest(path)


def _split_files(ws: Workspace) -> dict[str, tuple[Path, int, int]]:
    if not ws.splits_dir.is_dir():
        return {}
    out = {}
    for p in sorted(ws.splits_dir.glob("*.json")):
        st = p.stat()
        out[p.stem] = (p, st.st_size, st.st_mtime_ns)
    return out


def index_workspace(
    workspace: str | os.PathLike[str] | Workspace,
    paths: Iterable[str | os.PathLike[str]] = (),
    *,
    full: bool = False,
    wait_s: float = 60.0,
    progress: Progress | None = None,
    jobs: int | None = None,
) -> IndexReport:
    """Build or refresh the workspace's catalog; see the module docstring for the rules.

    ``jobs`` > 1 reads changed files in that many processes (spawned; each costs ~1 s of imports,
    so it pays only for many files on many cores — on a 2-core machine, 200 files: 1.01x).
    """
    t_start = time.perf_counter()
    ws = Workspace.of(workspace)
    if not ws.root.is_dir():
        raise CatalogError(f"{ws.root}: workspace folder does not exist; create it with an episodes/ folder inside")
    report = IndexReport(ws.root)
    report.orphaned = [ws.key(p) for p in orphaned_sidecars(ws)]
    with writer_lock(ws, wait_s):
        prior = _known_state(ws.catalog_path)
        state = None if full else prior
        rebuild = state is None
        known, known_splits = state if state is not None else ({}, {})

        files = {ws.key(p): p for p in find_episode_files(ws, paths)}
        before = prior[0] if prior is not None else {}
        for key in before:  # files indexed from extra paths stay while they exist, --full or not
            if key not in files and ws.resolve(key).is_file():
                files[key] = ws.resolve(key)
        report.removed = sorted(k for k in before if k not in files)

        to_read: list[FileStat] = []
        touched: list[FileStat] = []
        unchanged: dict[str, FileStat] = {}
        # Hashing reads whole files (images and all) and hashlib releases the GIL, so hashes run on
        # threads while this thread reads small topics. A known file whose size/mtime moved waits
        # for its hash (it decides read vs touch); a new file is read at once, its hash joins later.
        with ThreadPoolExecutor(max_workers=HASH_THREADS, thread_name_prefix="ghost-hash") as hasher:
            pending: dict[str, Future[str]] = {}
            undecided: list[FileStat] = []
            for key, path in sorted(files.items()):
                st = path.stat()  # taken before hash and read: a later edit shows up as a change next run
                side, side_hash = _sidecar(path)
                old = known.get(key)
                fs = FileStat(key, path, st.st_size, st.st_mtime_ns, "", side, side_hash)
                if old is not None and old["size_bytes"] == st.st_size and old["mtime_ns"] == st.st_mtime_ns:
                    fs.sha256 = old["sha256"]  # size and mtime unchanged: trust the stored hash, do not open the file
                    if old["annotations_sha256"] != side_hash:
                        to_read.append(fs)
                    else:
                        unchanged[key] = fs
                    continue
                pending[key] = hasher.submit(sha256_file, path)
                report.hashed += 1
                (to_read if old is None else undecided).append(fs)
            for fs in undecided:
                old = known[fs.key]
                fs.sha256 = pending.pop(fs.key).result()
                if old["sha256"] != fs.sha256 or old["annotations_sha256"] != fs.annotations_sha256:
                    to_read.append(fs)
                else:
                    touched.append(fs)
            # A duplicate is re-judged when the file it duplicated goes away or changes.
            changed = set(report.removed) | {fs.key for fs in to_read}
            for key in list(unchanged):
                if known[key]["duplicate_of"] in changed:
                    to_read.append(unchanged.pop(key))
            to_read += [fs for fs in touched if known[fs.key]["duplicate_of"] in changed]
            touched = [fs for fs in touched if known[fs.key]["duplicate_of"] not in changed]
            report.unchanged = len(unchanged)

            rereads = {fs.key for fs in to_read} | set(report.removed)
            report.invalid_total = sum(1 for k, r in known.items() if r["status"] == "invalid" and k not in rereads)
            splits_now = _split_files(ws)
            splits_changed = {n: (s, m) for n, (_, s, m) in splits_now.items()} != known_splits
            runs_fp = runs_fingerprint(ws)
            runs_changed = runs_fp != (stored_fingerprint(ws.catalog_path) or "")
            if not (rebuild or to_read or touched or report.removed or splits_changed or runs_changed):
                report.seconds = time.perf_counter() - t_start
                return report

            # Read every changed file before taking any database handle (the slow part).
            now = _dt.datetime.now(_dt.UTC)
            results: list[EpisodeRows] = []
            owner = {r["episode_id"]: k for k, r in known.items()
                     if r["episode_id"] and r["duplicate_of"] is None and r["status"] != "invalid"}
            owner = {e: k for e, k in owner.items() if k not in rereads}
            for i, (fs, rows) in enumerate(zip(to_read, _read_all(to_read, now, jobs), strict=True)):
                if progress:
                    progress(i, len(to_read), fs.key)
                report.files_read += 1
                if fs.key in pending:
                    fs.sha256 = rows.episode["sha256"] = pending.pop(fs.key).result()
                results.append(_judge(rows, fs, owner, now, report, known))
            if progress:
                progress(len(to_read), len(to_read), "")
        report.touched = [fs.key for fs in touched]
        report.invalid_total += len(report.invalid)

        _write(ws, rebuild, known, results, touched, report.removed, splits_now, now, runs_fp)
        report.wrote = True
    report.seconds = time.perf_counter() - t_start
    return report


def _judge(rows: EpisodeRows, fs: FileStat, owner: dict[str, str], now: _dt.datetime, report: IndexReport,
           known: dict[str, dict[str, Any]]) -> EpisodeRows:
    """Flag a second file with an already-owned episode id; record the outcome in the report."""
    eid = rows.episode_id
    if rows.status != "invalid" and eid:
        if eid in owner:
            rows = invalid_rows(fs, f"{fs.path}: duplicate episode_id {eid}, already indexed from "
                                f"{owner[eid]}; remove one copy", now, episode_id=eid, duplicate_of=owner[eid])
        else:
            owner[eid] = fs.key
    if rows.status == "invalid":
        report.invalid.append((fs.key, rows.episode["reason"]))
    (report.updated if fs.key in known else report.added).append(fs.key)
    return rows


def _read_all(to_read: list[FileStat], now: _dt.datetime, jobs: int | None) -> Iterator[EpisodeRows]:
    """Rows of each file, in order. Reading is independent per file, so it maps onto processes."""
    if jobs is None or jobs <= 1 or len(to_read) < 2:
        for fs in to_read:
            yield read_episode_rows(fs, now)
        return
    ctx = multiprocessing.get_context("spawn")  # no fork: the parent may hold DuckDB/thread state
    with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
        yield from pool.map(read_episode_rows, to_read, [now] * len(to_read), chunksize=8)


def _owned_episode_id(row: dict[str, Any] | None) -> str | None:
    """The episode id whose child rows belong to this episodes row (none for duplicates/invalid)."""
    if row is None or row["status"] == "invalid" or row["duplicate_of"] is not None:
        return None
    return row["episode_id"]


def _write(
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
    tmp = ws.root / f".catalog.duckdb.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    folder = steps_dir(ws.catalog_path)
    created: list[Path] = []  # generation files of this run: deleted again if the run fails
    for p in (tmp, Path(f"{tmp}.wal")):
        p.unlink(missing_ok=True)
    try:
        if not rebuild:
            shutil.copyfile(ws.catalog_path, tmp)  # the main file only: steps live in generations
        con = duckdb.connect(str(tmp))
        try:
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
            # A generation nobody points to any more is dropped; many or mostly-garbage ones are merged.
            con.execute("DELETE FROM step_generations WHERE generation NOT IN (SELECT generation FROM steps_location)")
            total, live = con.execute(
                "SELECT (SELECT coalesce(sum(num_rows), 0) FROM step_generations), "
                "(SELECT coalesce(sum(num_rows), 0) FROM steps_location)").fetchone()
            n_gens = len(generations(con))
            if n_gens > MAX_GENERATIONS or (n_gens > 1 and total and 1 - live / total > MAX_GARBAGE_FRACTION):
                _compact(con, folder, gen + 1, now, created)
            keep = {name for _, name in generations(con)}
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
    """Mirror ``splits/*.json`` into the ``splits`` table (the JSON files stay the truth)."""
    con.execute("DELETE FROM splits")
    for name, (path, size, mtime) in splits_now.items():
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
            counts = d.get("counts", {})
            row = [name, ws.key(path), size, mtime, d.get("created_at"), d.get("predicate"),
                   json.dumps(d.get("params", {}), sort_keys=True), d.get("seed"), d.get("val_frac"),
                   d.get("stratify"), counts.get("train"), counts.get("val")]
        except (OSError, ValueError, AttributeError):
            row = [name, ws.key(path), size, mtime, None, None, None, None, None, None, None, None]
        con.execute("INSERT INTO splits VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", row)


def _software_version() -> str:
    try:
        from ghost_logs.version import SOFTWARE_VERSION
    except ImportError:  # version.py lands with the reader/writer on main
        return "0.0.0+source"
    return SOFTWARE_VERSION
