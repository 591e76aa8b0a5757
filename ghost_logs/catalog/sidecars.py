"""The small files that travel with an episode: ``<ep>.annotations.json`` (sub-goal annotations)
and ``<ep>.meta.json`` (outcome and metadata corrections), and the ``.rrd`` Rerun export.

One list of what belongs to an episode, used by ``ghost episodes rm|mv`` (which carry them along),
by the indexer (which hashes the sidecars and, through :mod:`ghost_logs.catalog.scan`, reports
those whose episode is gone) and by ``split check``.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from ghost_logs.catalog.rows import sha256_file
from ghost_logs.workspace import (
    ANNOTATIONS_SUFFIX,
    META_SUFFIX,
    annotations_path,
    episode_stem,
    meta_path,
)

SIDECAR_SUFFIXES = (ANNOTATIONS_SUFFIX, META_SUFFIX)
RRD_SUFFIX = ".rrd"


def companions(episode: Path) -> list[Path]:
    """What exists in the places of ``episode``'s sidecars and ``.rrd`` (a link or a folder there
    included, so that ``rm``/``mv`` refuse it rather than leave it behind)."""
    paths = [annotations_path(episode), meta_path(episode), episode.with_name(episode_stem(episode) + RRD_SUFFIX)]
    return [p for p in paths if os.path.lexists(p)]


def _hash(path: Path) -> str:
    """The file's sha256; for something that is no regular file (a folder, a FIFO, a dangling link),
    a fixed digest of that fact, so the episode is re-read (and its sidecar refused) without opening it."""
    if path.is_file():
        return sha256_file(path)
    return hashlib.sha256(f"not a regular file: {path.name}".encode()).hexdigest()


def sidecar_digest(episode: Path | str) -> str | None:
    """One hash over the episode's sidecars (``None`` without any); a change to either re-reads it.

    With only an annotation sidecar it is that file's sha256, as catalogs and splits made before
    the metadata sidecar recorded it. A remote episode (a URL) has none: sidecars are local edits.
    """
    if isinstance(episode, str):
        return None
    ann, meta = annotations_path(episode), meta_path(episode)
    have = [p for p in (ann, meta) if os.path.lexists(p)]
    if not have:
        return None
    if have == [ann]:
        return _hash(ann)
    h = hashlib.sha256()
    for p in have:
        h.update(f"{p.name[len(episode_stem(episode)):]}:{_hash(p)}\n".encode())
    return h.hexdigest()
