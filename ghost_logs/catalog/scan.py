"""One walk of a local workspace's ``episodes/`` (or one listing of a remote one's): what ``ghost
index`` needs to know without opening a file.

Every ``.mcap`` with its stat (links followed), which of its sidecars are there, dangling links,
sidecars whose episode is gone, and sidecar temp files; one ``os.scandir`` per folder and one
``stat`` per episode, so that a re-index of an unchanged workspace costs about one directory walk.
Folders are walked as ``Path.rglob`` does: symlinked folders are not entered, unreadable ones skipped.
"""

from __future__ import annotations

import fnmatch
import os
import stat
from collections.abc import Container, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ghost_logs import storage
from ghost_logs.catalog.sidecars import SIDECAR_SUFFIXES, sidecar_digest
from ghost_logs.workspace import (
    ANNOTATIONS_SUFFIX,
    EPISODE_SUFFIX,
    META_SUFFIX,
    Workspace,
    annotations_path,
    episodes_only,
    find_remote_objects,
)

SIDECAR_TMP_GLOB = f".*{ANNOTATIONS_SUFFIX}.*.tmp"  # what a killed annotation write leaves
_NO_SIDECAR: tuple[Path | None, str | None] = (None, None)


@dataclass
class EpisodeScan:
    files: dict[str, tuple[str, os.stat_result]] = field(default_factory=dict)  # key -> (path, stat)
    # key -> (annotations sidecar, digest of all sidecars); URLs for a remote workspace
    sidecars: dict[str, tuple[Path | str | None, str | None]] = field(default_factory=dict)
    dangling: list[tuple[str, str]] = field(default_factory=list)  # (key, "dangling symlink to TARGET")
    vanished: list[str] = field(default_factory=list)  # listed, gone before its stat
    orphaned: list[Path | str] = field(default_factory=list)  # sidecars whose episode file is gone
    sidecar_temps: list[Path] = field(default_factory=list)
    remote: dict[str, storage.Stat] = field(default_factory=dict)  # a remote workspace's episodes: url -> Stat


def scan_remote(ws: Workspace, extra: Iterable[str | os.PathLike[str]] = ()) -> EpisodeScan:
    """A remote workspace's episodes, their sidecars and the orphaned sidecars, from one listing
    per prefix (no request per object)."""
    listed = find_remote_objects(ws, extra)
    out = EpisodeScan(remote=episodes_only(listed))
    for url in out.remote:
        ann = str(annotations_path(url))
        out.sidecars[url] = (ann if ann in listed else None), sidecar_digest(url, listed)
    out.orphaned = list(_orphans(listed, listed))
    return out


def _orphans(names: Iterable[str], episodes: Container[str]) -> Iterator[str]:
    """The sidecar names (or URLs) among ``names`` whose episode, ``<stem>.mcap`` beside them, is
    not in ``episodes``."""
    for name in names:
        suffix = next((s for s in SIDECAR_SUFFIXES if name.endswith(s)), None)
        if suffix is not None and name[: -len(suffix)] + EPISODE_SUFFIX not in episodes:
            yield name


def _entries(folder: Path) -> list[os.DirEntry[str]]:
    with os.scandir(folder) as it:
        return list(it)


def _walk(top: Path) -> Iterator[tuple[Path, str, list[os.DirEntry[str]]]]:
    """``(folder, its path relative to top with a trailing '/', its entries)``, top first."""
    stack = [(top, "")]
    while stack:
        folder, rel = stack.pop()
        try:
            entries = _entries(folder)
        except (PermissionError, FileNotFoundError, NotADirectoryError):
            continue
        yield folder, rel, entries
        for e in entries:
            try:
                if e.is_dir(follow_symlinks=False):
                    stack.append((folder / e.name, f"{rel}{e.name}/"))
            except OSError:
                continue


def scan_episodes(ws: Workspace) -> EpisodeScan:
    """The walk of ``ws.episodes_dir`` (empty when there is none); lists sorted as paths sort."""
    out = EpisodeScan()
    if not ws.episodes_dir.is_dir():
        return out
    base = ws.key(ws.episodes_dir) + "/"  # keys are lexical under the workspace: no realpath per file
    for folder, rel, entries in _walk(ws.episodes_dir):
        names = {e.name for e in entries}
        sidecars = {name for name in names if name.endswith(SIDECAR_SUFFIXES)}
        present: set[str] = set()
        prefix = base + rel
        for e in entries:
            if e.name.endswith(EPISODE_SUFFIX):
                _episode(out, folder, prefix, e, sidecars, present)
            elif fnmatch.fnmatchcase(e.name, SIDECAR_TMP_GLOB):
                out.sidecar_temps.append(folder / e.name)
        out.orphaned.extend(folder / name for name in _orphans(sidecars, present))
    out.files = dict(sorted(out.files.items()))
    out.dangling.sort(key=lambda d: Path(d[0]))
    out.orphaned.sort()
    return out


def _episode(out: EpisodeScan, folder: Path, prefix: str, e: os.DirEntry[str], sidecars: set[str],
             present: set[str]) -> None:
    """One ``.mcap`` entry; ``sidecars``: the folder's sidecar names (usually none, so the common
    file costs its stat and a few dict operations: the walk is most of an unchanged re-index)."""
    key = prefix + e.name
    try:
        st = e.stat()  # follows a link, as the indexer reads through it
    except OSError:
        if e.is_symlink():
            out.dangling.append((key, f"dangling symlink to {os.readlink(e.path)}"))
        elif not os.path.lexists(e.path):
            out.vanished.append(key)
        return
    present.add(e.name)
    if not stat.S_ISREG(st.st_mode):
        return
    out.files[key] = (e.path, st)  # a str: a Path per file would be half of an unchanged re-index's walk
    if sidecars:
        stem = e.name[: -len(EPISODE_SUFFIX)]
        ann, meta = stem + ANNOTATIONS_SUFFIX, stem + META_SUFFIX
        if ann in sidecars or meta in sidecars:  # hashed only when there is one (a few hundred bytes)
            path = folder / e.name
            out.sidecars[key] = (path.with_name(ann) if ann in sidecars else None, sidecar_digest(path))
            return
    out.sidecars[key] = _NO_SIDECAR
