"""The small files that travel with an episode: ``<ep>.annotations.json`` (sub-goal annotations)
and ``<ep>.meta.json`` (outcome and metadata corrections), and the ``.rrd`` Rerun export.

One list of what belongs to an episode, used by ``ghost episodes rm|mv`` (which carry them along),
by the indexer (which hashes the sidecars and, through :mod:`ghost_logs.catalog.scan`, reports
those whose episode is gone) and by ``split check``.

A remote episode's sidecars are the objects of those names beside it. Their digest comes from
what a listing gives (ETag and size; a small object's ETag is the MD5 of its bytes), so a warm
re-index or a ``split check`` of a remote workspace stays one listing, sidecars and all.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping
from pathlib import Path

from ghost_logs import storage
from ghost_logs.catalog.rows import sha256_file
from ghost_logs.workspace import (
    ANNOTATIONS_SUFFIX,
    META_SUFFIX,
    annotations_path,
    episode_stem,
    meta_path,
    rrd_path,
)

SIDECAR_SUFFIXES = (ANNOTATIONS_SUFFIX, META_SUFFIX)


def companion_names(episode: storage.Location) -> list[storage.Location]:
    """Where ``episode``'s sidecars and ``.rrd`` would be (whether or not they exist)."""
    return [annotations_path(episode), meta_path(episode), rrd_path(episode)]


def companions(episode: Path) -> list[Path]:
    """What exists in the places of ``episode``'s sidecars and ``.rrd`` (a link or a folder there
    included, so that ``rm``/``mv`` refuse it rather than leave it behind)."""
    return [p for p in companion_names(episode) if os.path.lexists(p)]  # type: ignore[arg-type]


def remote_companions(episode: str) -> list[str]:
    """The objects beside a remote ``episode`` that are its sidecars or ``.rrd`` (one lookup each)."""
    return [str(u) for u in companion_names(episode) if storage.stat(u) is not None]


def _hash(path: Path) -> str:
    """The file's sha256; for something that is no regular file (a folder, a FIFO, a dangling link),
    a fixed digest of that fact, so the episode is re-read (and its sidecar refused) without opening it."""
    if path.is_file():
        return sha256_file(path)
    return hashlib.sha256(f"not a regular file: {path.name}".encode()).hexdigest()


def sidecar_digest(episode: Path | str, listed: Mapping[str, storage.Stat] | None = None) -> str | None:
    """One hash over the episode's sidecars (``None`` without any); a change to either re-reads it.

    With only an annotation sidecar it is that file's sha256, as catalogs and splits made before
    the metadata sidecar recorded it. A remote episode (a URL): a hash of its sidecars' ETags and
    sizes, from ``listed`` (a listing of its prefix) or one lookup per sidecar.
    """
    if isinstance(episode, str):
        return _remote_digest(episode, listed)
    ann, meta = annotations_path(episode), meta_path(episode)
    have = [p for p in (ann, meta) if os.path.lexists(p)]
    if not have:
        return None
    if have == [ann]:
        return _hash(ann)  # type: ignore[arg-type]
    h = hashlib.sha256()
    for p in have:
        h.update(f"{p.name[len(episode_stem(episode)):]}:{_hash(p)}\n".encode())  # type: ignore[union-attr,arg-type]
    return h.hexdigest()


def _remote_digest(episode: str, listed: Mapping[str, storage.Stat] | None) -> str | None:
    h, stem, found = hashlib.sha256(), episode_stem(episode), False
    for u in (str(annotations_path(episode)), str(meta_path(episode))):
        st = listed.get(u) if listed is not None else storage.stat(u)
        if st is not None:
            found = True
            h.update(f"{storage.name_of(u)[len(stem):]}:etag={st.etag}:size={st.size_bytes}\n".encode())
    return h.hexdigest() if found else None
