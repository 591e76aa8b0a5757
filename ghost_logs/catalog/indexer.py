"""``ghost index``: build or refresh ``<workspace>/catalog.duckdb`` from the episode files.

Incremental rules (docs/catalog.md):

* a known file whose size and mtime are unchanged is not opened at all;
* when size or mtime changed, the file is hashed (sha256, streamed); an unchanged hash only
  refreshes size/mtime, a changed hash re-reads the file;
* a sidecar of annotations is hashed every run (it is a few hundred bytes); a changed sidecar
  re-reads its episode;
* a file that is gone loses its rows; a new file is hashed and read.

Integrity: a file read this run is fully verified before it may claim an episode id — its
hash pass also checks the data-section CRC (every byte), and the reader checks every CRC it uses.
A damaged file is an ``invalid`` row with the reason. When several files claim one episode id, the
valid complete one wins (``ok`` over a closed ``incomplete`` over an unclosed recording, then the
first path), whichever was indexed first; the others are ``invalid`` rows with ``duplicate_of``.

Robustness: a file that vanishes while the run reads it is skipped and reported
(``report.vanished``); a dangling symlink is reported with its target (``report.skipped``); an
unreadable file is an ``invalid`` row saying why. What killed runs left behind (temp catalogs,
unlisted step generations) is collected at the start of the next run.

Concurrency: writers serialize on ``catalog.lock`` (``flock``); a second ``ghost index`` waits up
to ``wait_s`` then fails clearly. Readers never see a write in progress (:mod:`ghost_logs.catalog.store`):
DuckDB lets only one *process* hold a write handle and refuses read-only opens meanwhile, so
writing in place would lock dashboards out for the whole write; the copy costs one file copy per
run that changes something, and nothing when nothing changed.
"""

from __future__ import annotations

import datetime as _dt
import os
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import duckdb

from ghost_logs import storage
from ghost_logs.catalog import index_state
from ghost_logs.catalog.annotations import sidecar_exists
from ghost_logs.catalog.rows import EpisodeRows, FileStat, invalid_rows, read_episode_rows
from ghost_logs.catalog.runs_index import FINGERPRINT_KEY, runs_fingerprint
from ghost_logs.catalog.sandbox import attach_catalog
from ghost_logs.catalog.scan import EpisodeScan, scan_episodes, scan_remote
from ghost_logs.catalog.schema import SCHEMA_VERSION
from ghost_logs.catalog.sidecars import sidecar_digest
from ghost_logs.catalog.steps import generation_damage, generations
from ghost_logs.catalog.store import collect_leftovers, write_catalog, writer_lock
from ghost_logs.errors import CatalogError
from ghost_logs.executors import ExecutorSpec, Task, open_executor
from ghost_logs.log.integrity import file_digest, tolerated
from ghost_logs.workspace import (
    Workspace,
    annotations_path,
    find_episode_files,
)

HASH_THREADS = 2

Progress = Callable[[int, int, str], None]


@dataclass
class IndexReport:
    workspace: Path | str
    added: list[str] = field(default_factory=list)
    updated: list[str] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    touched: list[str] = field(default_factory=list)      # size/mtime changed, content hash did not
    unchanged: int = 0
    invalid: list[tuple[str, str]] = field(default_factory=list)   # (path, reason) of files read this run
    invalid_total: int = 0   # invalid rows in the catalog after this run (read now or earlier)
    vanished: list[str] = field(default_factory=list)     # deleted while this run looked at them: skipped
    skipped: list[tuple[str, str]] = field(default_factory=list)   # (path, reason): dangling symlinks
    collected: list[str] = field(default_factory=list)    # leftovers of killed runs, deleted
    orphaned: list[str] = field(default_factory=list)  # sidecars whose episode file is gone
    repaired: str = ""   # the damage this run found in the catalog and rebuilt it for ("" when none)
    hashed: int = 0
    files_read: int = 0
    wrote: bool = False
    seconds: float = 0.0

    def summary(self) -> str:
        s = (f"indexed {self.workspace}: {len(self.added)} added, {len(self.updated)} updated, "
             f"{len(self.removed)} removed, {self.unchanged + len(self.touched)} unchanged, "
             f"{len(self.invalid)} invalid ({self.seconds:.2f} s)")
        if self.vanished:
            s += f"; {len(self.vanished)} vanished while indexing (skipped)"
        if self.skipped:
            s += f"; {len(self.skipped)} skipped (dangling symlinks)"
        if self.repaired:
            s += f"; repaired the catalog ({self.repaired}): rebuilt from the episode files"
        if self.collected:
            s += f"; collected {len(self.collected)} leftover(s) of interrupted runs"
        if self.invalid_total:
            s += (f"; {self.invalid_total} invalid file(s) in the catalog: "
                  "ghost episodes --where \"status = 'invalid'\"")
        if self.orphaned:
            s += (f"; {len(self.orphaned)} sidecar(s) without their episode (renamed or deleted by hand?): "
                  f"{', '.join(self.orphaned[:5])} — move them beside their episode, or delete them; "
                  "`ghost episodes mv|rm` keeps them together")
        return s


@dataclass
class _Known:
    rows: dict[str, dict[str, Any]]          # path -> episodes row
    splits: dict[str, tuple[int, int]]       # split -> (size, mtime)
    generations: set[str]                    # step generation files the catalog lists
    damage: str = ""                         # why the catalog must be rebuilt ("" when sound)
    runs_fingerprint: str = ""               # of the run files the catalog mirrors


@dataclass(frozen=True)
class _Digest:
    sha256: str | None
    problem: str | None      # why the file fails full verification (None: every byte checks)
    vanished: bool = False


_KNOWN_COLUMNS = ["path", "episode_id", "status", "record_status", "size_bytes", "mtime_ns", "sha256",
                  "annotations_sha256", "duplicate_of", "annotations_path"]


def _known_state(catalog: Path) -> _Known | None:
    """What the current catalog holds; None when a rebuild is needed (no catalog, another schema).
    A catalog that cannot be opened, or whose step table is damaged, comes back with ``damage``
    saying why: the run rebuilds it (every file re-read), as ``--full`` would. One connection for
    all of it (opening DuckDB is most of what an unchanged re-index costs)."""
    if not catalog.exists():
        return None
    # Not duckdb.connect(path): the client caches instances per path, and a Catalog open in
    # this process on the replaced file would hand back its stale instance. Our own queries on
    # our own file: no sandbox needed, and the step generations attach on the same connection.
    con = duckdb.connect(":memory:", config={"autoload_known_extensions": False,
                                             "autoinstall_known_extensions": False})
    try:
        try:
            attach_catalog(con, catalog, steps=False)
        except duckdb.Error as exc:
            return _Known({}, {}, set(), damage=f"the catalog file could not be opened ({str(exc).splitlines()[0]})")
        try:
            meta = dict(con.execute("SELECT key, value FROM catalog_meta").fetchall())
            if int(meta.get("schema_version", -1)) != SCHEMA_VERSION:
                return None
            rows = con.execute(f"SELECT {', '.join(_KNOWN_COLUMNS)} FROM episodes").fetchall()
            splits = con.execute("SELECT name, size_bytes, mtime_ns FROM splits").fetchall()
            gens = {name for _, name in generations(con)}
            listed = con.execute("SELECT file, num_rows FROM step_generations ORDER BY generation").fetchall()
        except (duckdb.Error, ValueError):
            return None  # a catalog from an older layout: rebuild, it is derived data
        damage = generation_damage(catalog, listed, con)
    finally:
        con.close()
    return _Known({r[0]: dict(zip(_KNOWN_COLUMNS, r, strict=True)) for r in rows},
                  {n: (s, m) for n, s, m in splits}, gens, damage, meta.get(FINGERPRINT_KEY, ""))


def _digest(path: Path | str) -> _Digest:
    """sha256 and full CRC verification in one streamed pass (run on the hash threads).

    A remote object uploaded by ghost carries its sha256 in its metadata (one HEAD request, no
    body read); the reader then verifies the summary and every chunk it reads, and the full
    check is ``ghost split check --full`` / ``ghost logs check``. Any other object is read in full."""
    if isinstance(path, str):
        try:
            sha = storage.recorded_sha256(path)
        except storage.StorageError as exc:
            return _Digest(None, str(exc))
        if sha is not None:
            return _Digest(sha, None)
    try:
        sha, problem = file_digest(path)
    except FileNotFoundError:
        return _Digest(None, None, vanished=True)
    except OSError as exc:
        return _Digest(None, f"{path}: cannot be read ({exc.strerror or exc}); check its permissions")
    return _Digest(sha, problem)


def _sidecar(path: Path | str) -> tuple[Path | str | None, str | None]:
    """The annotation sidecar (if any) and one hash over all sidecars (annotations, metadata)."""
    side = annotations_path(path)  # a remote one (an extra object outside the listed prefixes): one lookup
    return (side if sidecar_exists(side) else None), sidecar_digest(path)


def _split_files(ws: Workspace) -> dict[str, tuple[Path, int, int]]:
    if not ws.splits_dir.is_dir():
        return {}
    out = {}
    for p in sorted(ws.splits_dir.glob("*.json")):
        try:
            st = p.stat()
        except OSError:  # a dangling link: `split list` reports it; the index goes on
            continue
        out[p.stem] = (p, st.st_size, st.st_mtime_ns)
    return out


def _episode_files(ws: Workspace, paths: Iterable[str | os.PathLike[str]], before: dict[str, dict[str, Any]],
                   scan: EpisodeScan) -> tuple[dict[str, Path | str], dict[str, storage.Stat]]:
    """``{key: location}`` of every episode file to consider, and the stats a listing already gave
    (a remote workspace: one listing, no request per object; a local one: the walk of ``episodes/``)."""
    if ws.remote:
        return {url: url for url in scan.remote}, scan.remote
    files: dict[str, Path | str] = {key: Path(p) for key, (p, _) in scan.files.items()}
    stats = {key: storage.Stat(st.st_size, st.st_mtime_ns) for key, (_, st) in scan.files.items()}
    extra = list(paths)
    if extra:  # files or folders given on the command line, besides episodes/
        files.update((ws.key(p), p) for p in find_episode_files(ws, extra) if ws.key(p) not in files)
    for key in before:  # files indexed from extra paths stay while they exist, --full or not
        if key not in files and ws.resolve(key).is_file():
            files[key] = ws.resolve(key)
    return files, stats


def _stat(path: Path | str) -> storage.Stat:
    st = storage.stat(path)
    if st is None:
        raise FileNotFoundError(path)
    return st


@dataclass
class _Plan:
    """What a run must do, decided from stat (and, for changed files, the hash)."""

    to_read: list[FileStat] = field(default_factory=list)
    touched: list[FileStat] = field(default_factory=list)
    unchanged: dict[str, FileStat] = field(default_factory=dict)
    digests: dict[str, Future[_Digest]] = field(default_factory=dict)


def index_workspace(
    workspace: str | os.PathLike[str] | Workspace,
    paths: Iterable[str | os.PathLike[str]] = (),
    *,
    full: bool = False,
    wait_s: float = 60.0,
    progress: Progress | None = None,
    jobs: int | None = None,
    executor: ExecutorSpec | None = None,
) -> IndexReport:
    """Build or refresh the workspace's catalog; see the module docstring for the rules.

    ``jobs`` > 1 reads changed files in that many processes (spawned; each costs ~1 s of imports,
    so it pays only for many files on many cores — on a 2-core machine, 200 files: 1.01x).
    ``executor`` ray reads them as Ray tasks instead; either way this process alone writes the catalog.
    """
    t_start = time.perf_counter()
    ws = Workspace.of(workspace)
    if ws.remote:
        ws.root.mkdir(parents=True, exist_ok=True)  # the local cache folder of the remote workspace
    if not ws.root.is_dir():
        raise CatalogError(f"{ws.root}: workspace folder does not exist; create it with an episodes/ folder inside")
    report = IndexReport(ws.remote or ws.root)
    try:
        with writer_lock(ws, wait_s):
            _index_locked(ws, paths, full, progress, (jobs, executor), report)
    except OSError as exc:  # a full disk or a vanished folder while writing: the old catalog stands
        raise CatalogError(
            f"{ws.root}: indexing failed ({exc.strerror or exc}{f': {exc.filename}' if exc.filename else ''}); "
            "the previous catalog is unchanged. Fix the cause (free space?) and run `ghost index` again"
        ) from None
    report.seconds = time.perf_counter() - t_start
    return report


def _index_locked(ws: Workspace, paths: Iterable[str | os.PathLike[str]], full: bool, progress: Progress | None,
                  jobs: tuple[int | None, ExecutorSpec | None], report: IndexReport) -> None:
    paths = list(paths)
    scan = scan_remote(ws, paths) if ws.remote else scan_episodes(ws)
    report.orphaned = [p if isinstance(p, str) else ws.key(p) for p in scan.orphaned]
    report.skipped, report.vanished = scan.dangling, list(scan.vanished)
    splits_now = _split_files(ws)
    split_stats = {n: (sz, mt) for n, (_, sz, mt) in splits_now.items()}
    runs_fp = runs_fingerprint(ws)  # training runs under W/runs/: mirrored into the runs table
    if not ws.remote and not (full or paths):
        invalid_total = index_state.unchanged(ws, scan, split_stats, runs_fp)
        if invalid_total is not None:  # nothing changed since a sound catalog was last seen: no DuckDB
            report.unchanged, report.invalid_total = len(scan.files), invalid_total
            return
    prior = _known_state(ws.catalog_path)
    state = None if full or (prior is not None and prior.damage) else prior
    report.repaired = prior.damage if prior is not None else ""
    report.collected = collect_leftovers(ws, None if prior is None else prior.generations,
                                         None if ws.remote else scan.sidecar_temps)
    known = state.rows if state is not None else {}
    before = prior.rows if prior is not None else {}
    # Hashing reads whole files (images and all) and hashlib releases the GIL, so hashes run on
    # threads while this thread reads small topics.
    with ThreadPoolExecutor(max_workers=HASH_THREADS, thread_name_prefix="ghost-hash") as hasher:
        plan = _plan(ws, paths, known, before, hasher, report, scan)
        rereads = {fs.key for fs in plan.to_read} | set(report.removed)
        report.invalid_total = sum(1 for k, r in known.items() if r["status"] == "invalid" and k not in rereads)
        splits_changed = split_stats != (state.splits if state else {})
        runs_changed = runs_fp != (prior.runs_fingerprint if prior is not None else "")
        if not (state is None or plan.to_read or plan.touched or report.removed or splits_changed or runs_changed):
            index_state.save(ws, index_state.rows_digest(known, split_stats, runs_fp), report.invalid_total)
            return
        now = _dt.datetime.now(_dt.UTC)
        results = _read_verified(plan, now, jobs, progress, report)
    results = _claim_ids(results, known, rereads, now, report)
    for rows in results:
        key = rows.episode["path"]
        if rows.status == "invalid":
            report.invalid.append((key, rows.episode["reason"]))
        (report.updated if key in known else report.added).append(key)
    report.touched = [fs.key for fs in plan.touched]
    report.invalid_total += len(report.invalid)
    # before the swap: a run killed after it must not leave the old state trusted (best-effort: a
    # state that survives records the old catalog's inode, which the swapped-in copy never has)
    index_state.invalidate(ws)
    write_catalog(ws, state is None, known, results, plan.touched, report.removed, splits_now, now, runs_fp)
    report.wrote = True
    after = _known_state(ws.catalog_path)  # what was written, read back: the next no-change run needs no DuckDB
    if after is not None and not after.damage:
        index_state.save(ws, index_state.rows_digest(after.rows, after.splits, after.runs_fingerprint),
                         sum(1 for r in after.rows.values() if r["status"] == "invalid"))


def _plan(ws: Workspace, paths: Iterable[str | os.PathLike[str]], known: dict[str, dict[str, Any]],
          before: dict[str, dict[str, Any]], hasher: ThreadPoolExecutor, report: IndexReport,
          scan: EpisodeScan) -> _Plan:
    """Which files to read, touch or leave; starts the hashes of the files that changed.

    ``known``: rows to build on (empty for a rebuild); ``before``: rows of the catalog as it is."""
    files, listed = _episode_files(ws, paths, before, scan)
    sidecars = scan.sidecars
    plan = _Plan()
    undecided: list[FileStat] = []
    for key, path in sorted(files.items()):
        try:
            # taken before hash and read: a later edit shows up as a change next run
            st = listed[key] if key in listed else _stat(path)
            side, side_hash = sidecars[key] if key in sidecars else _sidecar(path)
        except FileNotFoundError:
            report.vanished.append(key)
            files.pop(key)
            continue
        old = known.get(key)
        fs = FileStat(key, path, st.size_bytes, st.mtime_ns, "", side, side_hash)
        if old is not None and old["size_bytes"] == st.size_bytes and old["mtime_ns"] == st.mtime_ns:
            fs.sha256 = old["sha256"]  # size and mtime unchanged: trust the stored hash, do not open the file
            if old["annotations_sha256"] != side_hash:
                plan.to_read.append(fs)
            else:
                plan.unchanged[key] = fs
            continue
        plan.digests[key] = hasher.submit(_digest, path)
        report.hashed += 1
        (plan.to_read if old is None else undecided).append(fs)
    for fs in undecided:  # a known file whose size/mtime moved: its hash decides read vs touch
        old, digest = known[fs.key], plan.digests[fs.key].result()
        if digest.vanished:
            report.vanished.append(fs.key)
            files.pop(fs.key)
            continue
        fs.sha256 = digest.sha256 or ""
        if old["sha256"] != fs.sha256 or old["annotations_sha256"] != fs.annotations_sha256:
            plan.to_read.append(fs)
        else:
            plan.touched.append(fs)
    report.removed = sorted(k for k in before if k not in files)
    # A duplicate is re-judged when the file it duplicated goes away or changes.
    changed = set(report.removed) | {fs.key for fs in plan.to_read}
    for key in list(plan.unchanged):
        if known[key]["duplicate_of"] in changed:
            plan.to_read.append(plan.unchanged.pop(key))
    plan.to_read += [fs for fs in plan.touched if known[fs.key]["duplicate_of"] in changed]
    plan.touched = [fs for fs in plan.touched if known[fs.key]["duplicate_of"] not in changed]
    report.unchanged = len(plan.unchanged)
    return plan


def _read_verified(plan: _Plan, now: _dt.datetime, jobs: tuple[int | None, ExecutorSpec | None],
                   progress: Progress | None,
                   report: IndexReport) -> list[EpisodeRows]:
    """Rows of every file to read; a file failing full verification becomes an ``invalid`` row,
    one that vanished meanwhile is dropped (and reported)."""
    results: list[EpisodeRows] = []
    for i, (fs, rows) in enumerate(zip(plan.to_read, _read_all(plan.to_read, now, jobs), strict=True)):
        if progress:
            progress(i, len(plan.to_read), fs.key)
        report.files_read += 1
        digest = plan.digests[fs.key].result() if fs.key in plan.digests else None
        if (digest is not None and digest.vanished) or (isinstance(fs.path, Path) and not os.path.lexists(fs.path)):
            report.vanished.append(fs.key)
            continue
        if digest is not None:
            fs.sha256 = rows.episode["sha256"] = digest.sha256 or ""
            unclosed = rows.episode.get("record_status") == "recording"  # no footer by nature: listed as is
            legacy = tolerated(digest.problem, rows.episode.get("format_version") or "")
            if digest.problem and not legacy and not unclosed and rows.status != "invalid":
                rows = invalid_rows(fs, digest.problem, now)
        results.append(rows)
    if progress:
        progress(len(plan.to_read), len(plan.to_read), "")
    return results


_RANK = {("ok", "complete"): 0, ("incomplete", "incomplete"): 1}  # anything else (unclosed): 2


def _rank(status: str, record_status: str | None) -> int:
    return _RANK.get((status, record_status or ""), 0 if status == "ok" else 2)


def _claim_ids(results: list[EpisodeRows], known: dict[str, dict[str, Any]], rereads: set[str],
               now: _dt.datetime, report: IndexReport) -> list[EpisodeRows]:
    """One owner per episode id — the best-ranked copy, then the first path; the others become
    ``invalid`` duplicate rows, including a known owner that a better copy now outranks."""
    claims: dict[str, list[tuple[int, str]]] = {}
    for key, row in known.items():
        if key not in rereads and row["episode_id"] and row["status"] != "invalid" and row["duplicate_of"] is None:
            claims.setdefault(row["episode_id"], []).append((_rank(row["status"], row["record_status"]), key))
    by_key = {r.episode["path"]: r for r in results}
    for r in results:
        if r.status != "invalid" and r.episode_id:
            claims.setdefault(r.episode_id, []).append((_rank(r.status, r.episode.get("record_status")), r.episode["path"]))
    out = list(results)
    demoted: list[EpisodeRows] = []
    for eid, cands in claims.items():
        cands.sort()
        winner = cands[0][1]
        for _, key in cands[1:]:
            reason = (f"{key}: duplicate episode_id {eid}, held by {winner} (a valid complete copy wins over an "
                      "incomplete or unclosed one, then the first path); remove one copy")
            if key in by_key:
                fs = _filestat(by_key[key].episode)
                out[out.index(by_key[key])] = invalid_rows(fs, reason, now, episode_id=eid, duplicate_of=winner)
            else:  # an owner from an earlier run, outranked now: demoted without reading it again
                demoted.append(invalid_rows(_filestat(known[key]), reason, now, episode_id=eid, duplicate_of=winner))
    # First: the writer deletes a batch's old rows by episode id before inserting the batch, so a
    # demoted owner must not come after the winner that now holds its id.
    return demoted + out


def _filestat(row: dict[str, Any]) -> FileStat:
    side = row.get("annotations_path")
    return FileStat(row["path"], storage.location(row["path"]), row["size_bytes"], row["mtime_ns"], row["sha256"],
                    storage.location(side) if side else None, row.get("annotations_sha256"))


def _read_all(to_read: list[FileStat], now: _dt.datetime,
              jobs: tuple[int | None, ExecutorSpec | None]) -> Iterator[EpisodeRows]:
    """Rows of each file, in order. Reading is independent per file, so it maps onto processes
    (``jobs[0]`` of them) or Ray tasks (``jobs[1]``); the rows come back here, to the one writer."""
    n, executor = jobs
    on_ray = executor is not None and executor.kind == "ray"
    if not on_ray and (n is None or n <= 1 or len(to_read) < 2):
        for fs in to_read:
            yield read_episode_rows(fs, now)
        return
    tasks = [Task(fs.key, read_episode_rows, (_absolute(fs) if on_ray else fs, now)) for fs in to_read]
    with open_executor(executor, n or 1) as ex:
        yield from (rows for _, rows in ex.run(tasks, ordered=True))


def _absolute(fs: FileStat) -> FileStat:
    """``fs`` with absolute local paths: a Ray worker's folder need not be this one's."""
    side = fs.annotations_path
    return replace(fs, path=Path(fs.path).absolute() if isinstance(fs.path, Path) else fs.path,
                   annotations_path=side.absolute() if isinstance(side, Path) else side)
