"""``ghost episodes rm|mv``: delete or move an episode file together with what belongs to it.

An episode's sidecars (annotations, outcome/metadata) and its ``.rrd`` export are found by the
episode's file name, so a rename by hand orphans them silently. These two functions carry them
along. The catalog is derived: the next ``ghost index`` drops or re-reads the rows (a move keeps
the content hash, so the moved file is re-hashed, not re-read, and its episode id stays).

Containment: every file removed or moved, and every destination, must resolve inside the workspace
(a move: inside its ``episodes/`` folder, where ``ghost index`` finds it); a symlinked episode is
read-only and refused (:func:`~ghost_logs.workspace.contained`, ``not_a_link``).

A remote episode (a URL; :mod:`ghost_logs.catalog.remote_files`) is moved by server-side copies
then deletes (S3 has no rename) and removed by deletes, inside the workspace's URL.
"""

from __future__ import annotations

import os
from pathlib import Path

from ghost_logs import storage
from ghost_logs.catalog.sidecars import companions
from ghost_logs.errors import CatalogError
from ghost_logs.text import is_printable
from ghost_logs.workspace import EPISODE_SUFFIX, Workspace, contained, episode_stem, not_a_link


def _episode(path: str | os.PathLike[str], ws: Workspace) -> Path:
    p = Path(path)
    if not p.name.endswith(EPISODE_SUFFIX):
        raise CatalogError(f"{p}: not an episode file (expected a {EPISODE_SUFFIX} path or an episode id)")
    not_a_link(p, "episode")
    if not p.is_file():
        raise CatalogError(f"{p}: no such episode file")
    contained(ws, p, "episode")
    return p


def _belonging(ep: Path, ws: Workspace) -> list[Path]:
    """The episode's companions, each checked like the episode (a sidecar may be a link too), and
    each a regular file, so the command cannot stop half-way on a folder."""
    out = []
    for c in companions(ep):
        contained(ws, c, "sidecar")
        if c.is_symlink() or not c.is_file():
            raise CatalogError(f"{c}: in the place of {ep.name}'s sidecar or export is no regular file "
                               "(a folder or a link); move or delete it by hand first")
        out.append(c)
    return out


def remove_episode(episode: str | os.PathLike[str], *,
                   workspace: str | os.PathLike[str] | Workspace) -> list[storage.Location]:
    """Delete the episode file, its sidecars and its ``.rrd``; returns what was removed."""
    ws = Workspace.of(workspace)
    if storage.is_url(episode):
        from ghost_logs.catalog.remote_files import remove_remote

        return list(remove_remote(os.fspath(episode), ws))
    ep = _episode(episode, ws)
    gone = [*_belonging(ep, ws), ep]
    for p in gone:
        p.unlink()
    return gone


def _destination(ep: Path, dest: str | os.PathLike[str], ws: Workspace) -> Path:
    dst = Path(dest)
    if dst.is_dir() or str(dest).endswith(("/", os.sep)):  # a trailing slash names a folder, made if missing
        dst = dst / ep.name
    stem = episode_stem(dst)
    if not dst.name.endswith(EPISODE_SUFFIX) or not stem:
        raise CatalogError(f"{dst}: the new name must be NAME{EPISODE_SUFFIX} (or give a folder, ending in /)")
    if not is_printable(dst.name):
        raise CatalogError(f"{str(dst)!r}: the new name holds a control character (newline, tab, "
                           "escape, ...); use printable characters")
    contained(ws, dst.parent, "destination folder", under=ws.episodes_dir)  # where `ghost index` finds it
    if dst.parent.exists() and not dst.parent.is_dir():
        raise CatalogError(f"{dst.parent}: is a file, not a folder; choose another destination")
    return dst


def move_episode(episode: str | os.PathLike[str], dest: str | os.PathLike[str], *,
                 workspace: str | os.PathLike[str] | Workspace) -> list[tuple[storage.Location, storage.Location]]:
    """Move (rename) the episode and everything that belongs to it; ``dest`` is a new ``.mcap`` path
    or a folder under the workspace's ``episodes/`` (an existing one, or one ending in ``/``), which is
    created when missing. Refuses to overwrite; all or nothing. Returns ``[(old, new), ...]``."""
    ws = Workspace.of(workspace)
    if storage.is_url(episode) or storage.is_url(dest):
        from ghost_logs.catalog.remote_files import move_remote

        return list(move_remote(os.fspath(episode), os.fspath(dest), ws))
    ep = _episode(episode, ws)
    dst = _destination(ep, dest, ws)
    old, new = episode_stem(ep), episode_stem(dst)
    moves = [(ep, dst)] + [(c, dst.with_name(new + c.name[len(old):])) for c in _belonging(ep, ws)]
    taken = [str(b) for _, b in moves if os.path.lexists(b)]
    if taken:
        raise CatalogError(f"{', '.join(taken)}: already exist(s); remove or choose another name")
    dst.parent.mkdir(parents=True, exist_ok=True)  # inside episodes/, checked by _destination
    done: list[tuple[storage.Location, storage.Location]] = []
    try:
        for a, b in moves:
            os.rename(a, b)  # same file system: atomic; across file systems: OSError, rolled back
            done.append((a, b))
    except OSError:
        for a, b in reversed(done):
            os.rename(b, a)
        raise
    return done
