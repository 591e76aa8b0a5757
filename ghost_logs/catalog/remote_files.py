"""``ghost episodes rm|mv`` on a remote workspace: the episode object and the sidecar / ``.rrd``
objects beside it, inside the workspace's URL (:func:`~ghost_logs.workspace.remote_contained`).

S3 has no rename, so a move is server-side copies to every new name, then deletes of the old
names. Each object appears whole or not at all, so at every moment the old name or the new one
holds the whole episode: a copy that fails removes the copies made (the old name stands); a
delete that fails after every copy succeeded leaves the new name complete and says which old
objects remain. The episode object goes first and last: its copy first (the sidecars then), its
old name deleted first, so an episode is never left without its sidecars. The catalog is derived,
as locally: the next ``ghost index`` picks up the change.
"""

from __future__ import annotations

from ghost_logs import storage
from ghost_logs.catalog.sidecars import remote_companions
from ghost_logs.errors import CatalogError
from ghost_logs.text import is_printable
from ghost_logs.workspace import EPISODE_SUFFIX, Workspace, episode_stem, remote_contained


def _episode(url: str, ws: Workspace) -> str:
    if not url.endswith(EPISODE_SUFFIX):
        raise CatalogError(f"{url}: not an episode object (expected a {EPISODE_SUFFIX} URL or an episode id)")
    remote_contained(ws, url, "episode")
    if storage.stat(url) is None:
        raise CatalogError(f"{url}: no such episode object")
    return url


def remove_remote(episode: str, ws: Workspace) -> list[str]:
    """Delete the episode object, then its sidecars and ``.rrd``; returns what was removed."""
    ep = _episode(episode, ws)
    todo = [ep, *remote_companions(ep)]
    for i, u in enumerate(todo):
        try:
            storage.delete(u)
        except storage.StorageError as exc:
            raise storage.StorageError(f"{exc}; removed so far: {', '.join(todo[:i]) or 'nothing'}; still there: "
                                       f"{', '.join(todo[i:])}") from None
    return todo


def _destination(ep: str, dest: str, ws: Workspace) -> str:
    if not storage.is_url(dest):
        raise CatalogError(f"{dest}: {ep} is remote, so the new name must be a URL under {ws.name}")
    dst = dest + storage.name_of(ep) if dest.endswith("/") else dest
    if not dst.endswith(EPISODE_SUFFIX) or not episode_stem(dst):
        raise CatalogError(f"{dst}: the new name must be NAME{EPISODE_SUFFIX} (or give a folder, ending in /)")
    if not is_printable(dst):
        raise CatalogError(f"{dst!r}: the new name holds a control character (newline, tab, escape, ...); "
                           "use printable characters")
    return remote_contained(ws, dst, "destination", under=str(ws.episodes_location))


def _copy_all(moves: list[tuple[str, str]]) -> None:
    """Every copy, or none: a failure deletes the copies made and says what stands."""
    made: list[str] = []
    for a, b in moves:
        try:
            storage.copy_object(a, b)
        except storage.StorageError as exc:
            left = []
            for m in made:
                try:
                    storage.delete(m)
                except storage.StorageError:
                    left.append(m)
            tail = f"; copies left over, delete them: {', '.join(left)}" if left else ""
            raise storage.StorageError(f"{exc}; nothing was moved, {moves[0][0]} is unchanged{tail}") from None
        made.append(b)


def move_remote(episode: str, dest: str, ws: Workspace) -> list[tuple[str, str]]:
    """Move the remote episode and its sidecars / ``.rrd`` to ``dest`` (a ``.mcap`` URL, or a
    prefix ending in ``/``) under the workspace's ``episodes/``; refuses to overwrite."""
    if not storage.is_url(episode):
        raise CatalogError(f"{episode}: the destination {dest} is remote; move a local episode with a local path")
    ep = _episode(episode, ws)
    dst = _destination(ep, dest, ws)
    old, new = episode_stem(ep), episode_stem(dst)
    moves = [(ep, dst)] + [(c, str(storage.sibling(dst, new + storage.name_of(c)[len(old):])))
                           for c in remote_companions(ep)]
    taken = [b for _, b in moves if storage.stat(b) is not None]
    if taken:
        raise CatalogError(f"{', '.join(taken)}: already exist(s); remove or choose another name")
    _copy_all(moves)
    for i, (a, _) in enumerate(moves):
        try:
            storage.delete(a)
        except storage.StorageError as exc:
            both = "both names hold the episode now" if i == 0 else "the old sidecars remain"
            raise storage.StorageError(
                f"{exc}; {dst} is complete with its sidecars, but {', '.join(x for x, _ in moves[i:])} could not be "
                f"deleted ({both}): delete {'with `ghost episodes rm ' + ep + '`' if i == 0 else 'them'}") from None
    return moves
