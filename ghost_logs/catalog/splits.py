"""Training splits: a catalog query frozen into ``<workspace>/splits/<name>.json`` and its body
(the file format: :mod:`ghost_logs.catalog.split_manifest`).

Training reads splits only through :func:`load_split` / :func:`check_split`, so a run is
reproducible from its split file alone: the predicate and parameters it came from, each
episode's id, path, size and content hash (and annotation hash), and the seeded, stratified
train/val assignment.
"""

from __future__ import annotations

import datetime as _dt
import os
import re
import stat
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from ghost_logs import storage
from ghost_logs.catalog.catalog import Catalog
from ghost_logs.catalog.query import check_predicate
from ghost_logs.catalog.schema import SCHEMA_VERSION
from ghost_logs.catalog.sidecars import sidecar_digest
from ghost_logs.catalog.split_manifest import BODY_SCHEMA, FORMAT, frame_counts, read_manifest, write_manifest
from ghost_logs.errors import CatalogError
from ghost_logs.text import printable
from ghost_logs.workspace import Workspace, contained, find_remote_objects

NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")  # checked with fullmatch: `$` allows a trailing "\n"
STRATIFY_COLUMNS = ("task", "embodiment", "kind", "source", "variant", "policy")


def validate_name(name: str) -> str:
    """A split name is a file name, never a path: letters, digits, '.', '_', '-'."""
    if not isinstance(name, str) or not NAME_RE.fullmatch(name) or ".." in name or name.endswith(".json"):
        raise CatalogError(
            f"split name {name!r} is not allowed; use letters, digits, '.', '_' and '-' (no '/', no '..', "
            "at most 128 characters), e.g. 'mug-in-bin-v1'"
        )
    return name


def split_path(workspace: str | os.PathLike[str] | Workspace, name: str) -> Path:
    return Workspace.of(workspace).splits_dir / f"{validate_name(name)}.json"


@dataclass
class Split:
    name: str
    header: dict[str, Any]   # the split file's JSON header (everything but the episodes)
    frame: pl.DataFrame      # one row per episode (split_manifest.BODY_SCHEMA)
    path: Path
    manifest_sha256: str  # sha256 of the header file's bytes as read (or written); it pins the body's hash
    _entries: list[dict[str, Any]] | None = field(default=None, repr=False)

    @property
    def episodes(self) -> list[dict[str, Any]]:
        """The entries as dicts (a ``ghost.split/1`` file's as listed, with any keys a later version added)."""
        if self._entries is None:
            self._entries = self.frame.to_dicts()
        return self._entries

    @property
    def data(self) -> dict[str, Any]:
        """The header with the entries under ``"episodes"`` (the whole split as one JSON-able dict)."""
        return {**self.header, "episodes": self.episodes}

    @property
    def counts(self) -> dict[str, Any]:
        """Train/val counts in total, per task and per embodiment, counted from the entries."""
        return frame_counts(self.frame)

    def ids(self, part: str | None = None) -> list[str]:
        """Episode ids, optionally only of ``part`` ('train' or 'val')."""
        f = self.frame if part is None else self.frame.filter(pl.col("split") == part)
        return f["episode_id"].to_list()

    @property
    def train(self) -> list[dict[str, Any]]:
        return [e for e in self.episodes if e["split"] == "train"]

    @property
    def val(self) -> list[dict[str, Any]]:
        return [e for e in self.episodes if e["split"] == "val"]


@dataclass
class SplitCheck:
    name: str
    ok: bool
    checked: int
    changed: list[tuple[str, str]] = field(default_factory=list)   # (path, what changed)
    missing: list[str] = field(default_factory=list)
    moved: dict[str, str] = field(default_factory=dict)   # missing path -> where the same file is now

    def summary(self) -> str:
        if self.ok:
            return f"split {self.name}: all {self.checked} episode files unchanged"
        parts = [f"{printable(p)}: {why}" for p, why in self.changed] + [
            f"{printable(p)}: moved to {printable(self.moved[p])}" if p in self.moved else f"{printable(p)}: missing"
            for p in self.missing]
        return f"split {self.name}: {len(self.changed)} changed, {len(self.missing)} missing: " + "; ".join(parts[:10])


def assign(
    ids: list[str], strata: list[str], val_frac: float, seed: int
) -> dict[str, str]:
    """``{episode id: 'train' | 'val'}``: :func:`assign_parts` for lists."""
    frame = pl.DataFrame({"id": ids, "stratum": strata}, schema={"id": pl.Utf8, "stratum": pl.Utf8})
    return dict(zip(ids, assign_parts(frame["id"], frame["stratum"], val_frac, seed).to_list(), strict=True))


def assign_parts(ids: pl.Series, strata: pl.Series, val_frac: float, seed: int) -> pl.Series:
    """Seeded, stratified train/val assignment, ``'train'`` or ``'val'`` per row of ``ids``: each
    stratum (sorted) gets its validation count from :func:`_val_counts`; its episode ids are sorted,
    permuted by ``np.random.default_rng(seed)``, and the first that many go to val. The result
    depends only on the set of ids, their strata, ``val_frac`` and ``seed``. Column-wise: one
    sort, then one permutation per stratum (Polars sorts strings by code point, as Python does).
    """
    if not 0.0 <= val_frac < 1.0:
        raise CatalogError(f"--val-frac must be in [0, 1), got {val_frac}")
    rng = np.random.default_rng(seed)
    order = pl.DataFrame({"id": ids, "stratum": strata}).with_row_index("row")
    # ids from the catalog come sorted: then a stable sort by stratum alone keeps them so
    order = order.sort("stratum", maintain_order=True) if ids.is_sorted() else order.sort("stratum", "id")
    sizes = order.group_by("stratum", maintain_order=True).len()
    n_val = _val_counts(dict(sizes.iter_rows()), val_frac)
    rows = order["row"].to_numpy()
    is_val = np.zeros(len(rows), dtype=bool)
    start = 0
    for stratum, n in sizes.iter_rows():
        members = rows[start:start + n]
        is_val[members[rng.permutation(n)[: n_val[stratum]]]] = True
        start += n
    return pl.Series("split", ["train", "val"]).gather(is_val.astype(np.uint32))


def _val_counts(sizes: dict[str, int], val_frac: float) -> dict[str, int]:
    """Validation episodes per stratum: ``round(val_frac * total)`` overall (at least 1 of 2 or more),
    shared out by largest remainder, so small strata don't each round down to none (8 episodes at
    0.1 give 1, not 0). Strata keep a training episode where they can; when only single-episode
    strata are left to give (ten tasks of one episode each), they give whole, so the split still
    has its validation share."""
    total = sum(sizes.values())
    want = int(np.floor(val_frac * total + 0.5))
    if val_frac > 0 and total >= 2:
        want = max(want, 1)
    want = min(want, total - 1) if total else 0  # the split keeps a training episode
    exact = {s: val_frac * n for s, n in sizes.items()}
    counts = {s: int(np.floor(x)) for s, x in exact.items()}
    # leftover val episodes go to the strata with the largest remainders (ties: larger, then by name)
    order = sorted(sizes, key=lambda s: (-(exact[s] - counts[s]), -sizes[s], s))
    for singletons in (False, True):  # first keep a training episode per stratum; then singletons give whole
        for s in order:
            if sum(counts.values()) >= want:
                return counts
            if counts[s] < sizes[s] - 1 or (singletons and sizes[s] == 1 and counts[s] == 0):
                counts[s] += 1
    return counts


def create_split(
    workspace: str | os.PathLike[str] | Workspace,
    name: str,
    where: str,
    params: Mapping[str, Any] | None = None,
    *,
    val_frac: float = 0.1,
    seed: int = 0,
    stratify: str | None = "task",
    overwrite: bool = False,
    catalog: Catalog | None = None,
    reindex: bool = False,
    notify: Callable[[str], None] | None = None,
    check_files: bool = True,
) -> Split:
    """Freeze the ``ok`` episodes matching ``where`` into ``splits/<name>.json`` and its body (atomic write).

    The split pins what the catalog says about each file (size, mtime, hashes), so the catalog must
    be current for them: when a matching file (or its sidecars) changed or vanished since the last
    ``ghost index``, this refuses — or, with ``reindex``, indexes the workspace first and says so
    through ``notify`` — so that a fresh split always passes :func:`check_split`. ``check_files=False``
    skips that check, for synthetic catalogs that have no files (benchmarks).
    """
    ws = Workspace.of(workspace)
    path = split_path(ws, name)
    if path.exists() and not overwrite:
        raise CatalogError(f"{path}: split {name!r} exists; splits are frozen — pick a new name or pass --overwrite")
    if stratify is not None and stratify not in STRATIFY_COLUMNS:
        raise CatalogError(f"--stratify {stratify!r} is not one of {', '.join(STRATIFY_COLUMNS)} (or omit it)")
    # Only complete, valid episodes go into a split; the user predicate is ANDed in, sandboxed.
    # Checked alone first: a predicate that closes the wrapper's bracket must not escape the filter.
    if where and where.strip():
        check_predicate(where, "episodes")
    pred = f"status = 'ok' AND ({where})" if where and where.strip() else "status = 'ok'"
    columns = _split_columns(stratify)
    df, meta = _matching(ws, catalog, pred, params, columns)
    stale = _stale(ws, df) if check_files else []
    if stale and not reindex:
        raise CatalogError(
            f"split {name!r}: the catalog is stale for {len(stale)} of the files it would freeze "
            f"({'; '.join(stale[:3])}); run `ghost index --workspace {ws.root}` first (the CLI does it for you)")
    if stale:
        from ghost_logs.catalog.indexer import index_workspace

        if notify:
            notify(f"catalog was stale for {len(stale)} file(s) ({stale[0]}); re-indexing {ws.root} first")
        index_workspace(ws)
        df, meta = _matching(ws, catalog, pred, params, columns)
    if df.height == 0:
        raise CatalogError(f"split {name!r}: no ok episode matches {where!r} with {dict(params or {})}; check the predicate with `ghost episodes --where`")
    return _freeze(ws, path, df, meta, {"name": name, "predicate": where, "params": dict(params or {}),
                                         "val_frac": val_frac, "seed": seed, "stratify": stratify})


def _freeze(ws: Workspace, path: Path, df: pl.DataFrame, meta: dict[str, str], spec: dict[str, Any]) -> Split:
    """Assign train/val to the matching rows ``df`` and write the split (header and body)."""
    stratify = spec["stratify"]
    strata = df[stratify].cast(pl.Utf8).fill_null("None") if stratify else pl.repeat("", df.height, eager=True)
    episodes = df.with_columns(assign_parts(df["episode_id"], strata, spec["val_frac"], spec["seed"]))
    header = {
        "format": FORMAT, "name": spec["name"],
        "created_at": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "predicate": spec["predicate"], "params": spec["params"], "val_frac": spec["val_frac"], "seed": spec["seed"],
        "stratify": stratify,
        "catalog": {"schema_version": int(meta.get("schema_version", SCHEMA_VERSION)),
                    "updated_at": meta.get("updated_at", ""), "software_version": meta.get("software_version", "")},
        "software_version": _software_version(),
        "counts": frame_counts(episodes),
    }
    contained(ws, path, "split file")  # a `splits/` linked out of the workspace is not written through
    m = write_manifest(path, header, episodes)
    return Split(spec["name"], m.header, m.episodes, path, m.sha256)


def _split_columns(stratify: str | None) -> list[str]:
    """What a split stores of each episode, and its stratify column: no more (strings cost at 10^6 rows)."""
    body = [c for c in BODY_SCHEMA if c != "split"]
    return body + ([stratify] if stratify and stratify not in body else [])


def _matching(ws: Workspace, catalog: Catalog | None, pred: str, params: Mapping[str, Any] | None,
              columns: list[str]) -> tuple[Any, dict[str, str]]:
    cat = catalog or Catalog(ws)
    try:
        return cat.episodes(pred, params, columns=columns, order_by="episode_id"), cat.meta()
    finally:
        if catalog is None:
            cat.close()


def _stale(ws: Workspace, df: Any) -> list[str]:
    """Rows whose file or sidecars differ from what the catalog recorded: ``"path: why"``."""
    out = []
    listed = _listed(ws)
    for r in df.select("path", "size_bytes", "mtime_ns", "annotations_sha256").iter_rows(named=True):
        p = ws.resolve(r["path"])
        st = listed[r["path"]] if r["path"] in listed else storage.stat(p)
        if st is None:
            out.append(f"{r['path']}: gone")
            continue
        if (st.size_bytes, st.mtime_ns) != (r["size_bytes"], r["mtime_ns"]):
            out.append(f"{r['path']}: changed")
        elif sidecar_digest(p, listed if ws.remote else None) != r["annotations_sha256"]:
            out.append(f"{r['path']}: sidecars changed")
    return out


def _listed(ws: Workspace) -> dict[str, storage.Stat]:
    """A remote workspace's objects (episodes and sidecars) by one listing (``{}`` for a local
    one), so that checking a split of N remote episodes costs N / 1000 listing requests, not N lookups."""
    return find_remote_objects(ws) if ws.remote else {}


def load_split(workspace: str | os.PathLike[str] | Workspace, name: str) -> Split:
    """The split, checked against its schema (:mod:`ghost_logs.catalog.split_manifest`)."""
    path = split_path(workspace, name)
    try:
        m = read_manifest(path)
    except FileNotFoundError:
        have = ", ".join(list_splits(workspace)) or "none"
        raise CatalogError(f"{path}: no split named {name!r} (splits: {have}); make one with `ghost split create`") from None
    return Split(name, m.header, m.episodes, path, m.sha256, m.entries)


def list_splits(workspace: str | os.PathLike[str] | Workspace) -> list[str]:
    ws = Workspace.of(workspace)
    if not ws.root.is_dir():
        raise CatalogError(f"{ws.root}: workspace folder does not exist; pass --workspace DIR (or set GHOST_WORKSPACE)")
    d = ws.splits_dir
    return sorted(p.stem for p in d.glob("*.json") if NAME_RE.fullmatch(p.stem)) if d.is_dir() else []


def check_split(
    workspace: str | os.PathLike[str] | Workspace, name: str, *, full: bool = False
) -> SplitCheck:
    """Are the split's episode files (and annotation sidecars) still what was frozen?

    A file whose size and mtime match the split is trusted without hashing (the indexer's rule);
    otherwise, or with ``full=True``, it is hashed. Training calls this and refuses on failure.
    A remote episode (URL) is found in one listing of the workspace; its mtime is a version stamp
    of LastModified and the ETag (:mod:`ghost_logs.storage`), and hashing it downloads it.
    """
    ws = Workspace.of(workspace)
    split = load_split(ws, name)
    result = SplitCheck(name, True, len(split.episodes))
    listed = _listed(ws)
    for e in split.episodes:
        p = ws.resolve(e["path"])
        try:
            st = listed.get(e["path"]) if e["path"] in listed else p.stat() if isinstance(p, Path) else storage.stat(p)
        except FileNotFoundError:
            st = None
        if st is None:
            result.missing.append(e["path"])
            continue
        if isinstance(st, os.stat_result):
            if not stat.S_ISREG(st.st_mode):  # a folder, a FIFO (reading one would block) or a device
                result.changed.append((e["path"], "not a regular file"))
                continue
            st = storage.Stat(st.st_size, st.st_mtime_ns)
        if full or st.size_bytes != e["size_bytes"] or st.mtime_ns != e["mtime_ns"]:
            if st.size_bytes != e["size_bytes"] or storage.sha256_of(p) != e["sha256"]:
                result.changed.append((e["path"], "content changed (sha256 differs)"))
                continue
        if sidecar_digest(p, listed if ws.remote else None) != e.get("annotations_sha256"):
            result.changed.append((e["path"], "sidecars changed (sub-goal annotations or outcome/metadata)"))
    result.moved = _moved(ws, split, result.missing)
    result.ok = not (result.changed or result.missing)
    return result


def _moved(ws: Workspace, split: Split, missing: list[str]) -> dict[str, str]:
    """``{frozen path: path now}`` for missing files the catalog knows elsewhere by the same content hash."""
    if not missing or not ws.catalog_path.exists():
        return {}
    want = {e["path"]: e["sha256"] for e in split.episodes if e["path"] in missing}
    try:
        with Catalog(ws) as cat:
            df = cat.episodes("sha256 IN (SELECT unnest($h))", {"h": sorted(set(want.values()))},
                              columns=["path", "sha256"])
    except CatalogError:
        return {}
    now = {h: p for p, h in df.iter_rows() if storage.stat(ws.resolve(p)) is not None}
    return {p: now[h] for p, h in want.items() if h in now}


def require_split(workspace: str | os.PathLike[str] | Workspace, name: str) -> Split:
    """Load a split for training; raise :class:`CatalogError` if any file changed or vanished."""
    check = check_split(workspace, name)
    if not check.ok:
        raise CatalogError(check.summary() + "; re-create the split (new name) or restore the files")
    return load_split(workspace, name)


def _software_version() -> str:
    try:
        from ghost_logs.version import SOFTWARE_VERSION
    except ImportError:  # version.py lands with the reader/writer on main
        return "0.0.0+source"
    return SOFTWARE_VERSION
