"""The no-change check of ``ghost index``: a compact state file beside the catalog, so that a
re-index of an unchanged workspace needs the walk of ``episodes/`` and no DuckDB at all.

``.catalog.state.json`` holds one digest of every indexed episode's (path, size, mtime_ns,
sidecar hash), of the split files' (name, size, mtime_ns) and of the run files' fingerprint, and
the catalog's identity: the stat (size, mtime_ns, inode, ctime_ns) of ``catalog.duckdb``, of its
WAL and of every step-generation file, and a hash of the catalog's file headers (DuckDB rewrites
them at every checkpoint: the catalog's own version). It is written only under the writer lock, from a catalog the
full path has just opened and found sound (no damage, no leftovers), and deleted before the
catalog is replaced. A run trusts it only when the catalog's identity is what it recorded — any
other writer (one that opened ``catalog.duckdb`` in place, a copy put over it) changes that stat
and sends the run down the full path — and when the walk gives the same digest; any change to
any episode, sidecar, split or run file does the same. Leftovers of killed runs (temp catalogs,
stray generations, sidecar temp files) also send it down the full path, which collects them.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import stat
from array import array
from pathlib import Path
from typing import Any

from ghost_logs.atomic import atomic_write_text
from ghost_logs.catalog.scan import EpisodeScan
from ghost_logs.catalog.schema import SCHEMA_VERSION
from ghost_logs.catalog.steps import steps_dir
from ghost_logs.catalog.store import TMP_PREFIX
from ghost_logs.workspace import Workspace

STATE_FILE = ".catalog.state.json"
FORMAT = 1
HEADER_BYTES = 12288  # DuckDB's main header and its two database headers (4 KiB each)


def _stat(path: os.PathLike[str] | str) -> list[int] | None:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return [st.st_size, st.st_mtime_ns, st.st_ino, st.st_ctime_ns]


def _header_digest(path: Path) -> str | None:
    """sha256 of the catalog's first :data:`HEADER_BYTES`: DuckDB's file headers, rewritten (their
    iteration counter) by every checkpoint — a write the stat alone could miss (same size, within
    the clock's tick) still changes them."""
    try:
        with open(path, "rb") as f:
            return hashlib.sha256(f.read(HEADER_BYTES)).hexdigest()
    except FileNotFoundError:
        return None


def catalog_identity(ws: Workspace) -> list[Any] | None:
    """The stat of the catalog, its WAL and every file of its step folder, and the digest of the
    catalog's headers; None when there is no catalog or a killed writer's temp copy lies beside it
    (the full path collects it)."""
    cat = _stat(ws.catalog_path)
    if cat is None:
        return None
    cat.append(_header_digest(ws.catalog_path))
    with os.scandir(ws.root) as it:
        if any(e.name.startswith(TMP_PREFIX) for e in it):
            return None
    folder = steps_dir(ws.catalog_path)
    try:
        with os.scandir(folder) as it:
            steps = sorted([e.name, _stat(e.path)] for e in it)
    except FileNotFoundError:
        steps = []
    return [FORMAT, SCHEMA_VERSION, cat, _stat(f"{ws.catalog_path}.wal"), steps]


def content_digest(keys: list[str], sizes: list[int], mtimes_ns: list[int], sides: list[str | None],
                   splits: dict[str, tuple[int, int]], runs_fingerprint: str) -> str:
    """One hash of (key, size, mtime_ns, sidecar hash) per episode file, the lists in key order,
    the split files' (size, mtime_ns) and the runs fingerprint (joined whole: a string per file
    costs more)."""
    h = hashlib.sha256("\0".join(keys).encode())
    h.update(array("q", sizes).tobytes())
    h.update(array("q", mtimes_ns).tobytes())
    h.update("\0".join([x or "" for x in sides]).encode())
    h.update(json.dumps([sorted(splits.items()), runs_fingerprint]).encode())
    return h.hexdigest()


def scan_digest(scan: EpisodeScan, splits: dict[str, tuple[int, int]], runs_fingerprint: str) -> str:
    """The digest of a walk (its files are in key order)."""
    stats = [st for _, st in scan.files.values()]
    sides = scan.sidecars
    return content_digest(list(scan.files), [st.st_size for st in stats], [st.st_mtime_ns for st in stats],
                          [sides[k][1] for k in scan.files], splits, runs_fingerprint)


def rows_digest(rows: dict[str, dict[str, Any]], splits: dict[str, tuple[int, int]], runs_fingerprint: str) -> str:
    """The digest of the catalog's own rows (:func:`ghost_logs.catalog.indexer._known_state`)."""
    keys = sorted(rows)
    r = [rows[k] for k in keys]
    return content_digest(keys, [x["size_bytes"] for x in r], [x["mtime_ns"] for x in r],
                          [x["annotations_sha256"] for x in r], splits, runs_fingerprint)


def save(ws: Workspace, digest: str, invalid_total: int) -> None:
    """Record that the catalog as it is now mirrors content ``digest``. Under the writer lock only.

    Best-effort: the state only saves a later run time, so a failed write (full disk, a folder
    one cannot write) leaves the index a success; the state file is then removed so it is never
    stale. Remote workspaces keep none (their runs never take the no-change path)."""
    if ws.remote:
        return
    try:
        identity = catalog_identity(ws)
        if identity is not None:
            atomic_write_text(ws.root / STATE_FILE, json.dumps({"identity": identity, "digest": digest,
                                                                "invalid_total": invalid_total}))
            return
    except OSError:
        pass
    invalidate(ws)


def invalidate(ws: Workspace) -> None:
    """Forget the state: the catalog is about to change. Best-effort, and safe when it fails: a
    state left behind records the old catalog's identity (inode, ctime_ns, header hash among it),
    and the new catalog is always a temp copy swapped in by ``os.replace``
    (:func:`ghost_logs.catalog.store.write_catalog`): a file created while the old one still held
    its inode, so another inode (and should a later swap reuse the inode, another ctime_ns), with
    headers its own checkpoint wrote. So a state that outlives a swap never matches the catalog it
    finds, and the next run takes the full path (tests/catalog/test_index_state.py puts an old
    state back after a swap)."""
    with contextlib.suppress(OSError):
        os.unlink(ws.root / STATE_FILE)


MAX_STATE_BYTES = 4096  # a state is ~300 bytes; anything bigger is not one of ours


def _load(path: Path) -> dict[str, Any] | None:
    """The state at ``path`` when it is a small regular file of the expected shape, else None.

    A hostile or corrupt file (a FIFO, a huge or deeply nested one, out-of-range numbers) is
    ignored, never trusted, and cannot block or crash the run."""
    try:
        st = os.lstat(path)
        if not stat.S_ISREG(st.st_mode) or st.st_size > MAX_STATE_BYTES:
            return None
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW)  # swapped for a FIFO since: no wait
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                return None
            data = os.read(fd, MAX_STATE_BYTES + 1)
        finally:
            os.close(fd)
        state = json.loads(data.decode("utf-8"))
    except Exception:  # any unreadable state (RecursionError, bad UTF-8, ...) means "no state"
        return None
    if not (isinstance(state, dict) and isinstance(state.get("identity"), list)
            and isinstance(state.get("digest"), str) and type(state.get("invalid_total")) is int
            and state["invalid_total"] >= 0):
        return None
    return state


def unchanged(ws: Workspace, scan: EpisodeScan, splits: dict[str, tuple[int, int]], runs_fingerprint: str) -> int | None:
    """The catalog's count of invalid rows when nothing changed since the state was saved (the
    catalog, the walk, the splits and runs), else None: the full path decides."""
    if scan.sidecar_temps:
        return None
    state = _load(ws.root / STATE_FILE)
    if state is None:
        return None
    try:
        if state["identity"] != catalog_identity(ws) or state["digest"] != scan_digest(scan, splits, runs_fingerprint):
            return None
    except OSError:
        return None
    return state["invalid_total"]
