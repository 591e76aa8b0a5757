"""``ghost doctor --fix trim``: copy an episode without its idle head and tail, as a new episode.

Never in place: the copy gets its own file and episode id (uuid5 of the original id and the kept
range, so trimming again gives the same id) and ``extra.trimmed_from``; the original stays.
For a remote episode the copy is written in a local temporary folder and uploaded beside it
(:func:`ghost_logs.storage.publish`: whole or not at all; a failed upload keeps the local copy).
The copy is :func:`ghost_logs.log.copy.copy_episode`'s: steps keep their log times, events inside
the range are kept with their steps renumbered, images are re-encoded in their camera's format.
"""

from __future__ import annotations

import dataclasses
import os
import uuid
from pathlib import Path

from ghost_logs import storage
from ghost_logs.doctor.config import DoctorConfig
from ghost_logs.doctor.episode import load_episode
from ghost_logs.doctor.robot import idle_trim
from ghost_logs.errors import GhostError
from ghost_logs.log.copy import copy_episode
from ghost_logs.log.reader import EpisodeReader
from ghost_logs.workspace import episode_stem

_TRIM_NAMESPACE = uuid.UUID("6f1c3c1e-5d0a-4c67-9a51-0b7e2f8d4a21")


def trimmed_path(path: storage.Location, first: int, last: int) -> storage.Location:
    return storage.sibling(path, f"{episode_stem(path)}.trim{first}-{last}.mcap")


def trim_idle(path: str | os.PathLike[str], config: DoctorConfig | None = None) -> storage.Location | None:
    """Write the trimmed copy of ``path`` beside it when its idle head or tail exceeds the
    ROB005 threshold; returns the new file (or object), or None when there is nothing to trim."""
    where = storage.location(path)
    with EpisodeReader(where) as reader:
        first, last, finding = idle_trim(load_episode(reader), config or DoctorConfig())
        if finding is None:
            return None
        out = trimmed_path(where, first, last)
        if isinstance(out, Path):
            return write_range(reader, out, first, last)
        return _upload_range(reader, out, first, last)


def _upload_range(reader: EpisodeReader, url: str, first: int, last: int) -> str:
    if storage.stat(url) is not None:
        raise GhostError(f"{url}: already exists; delete it first to write the trimmed copy again")
    storage.build_and_publish(url, lambda local: write_range(reader, local, first, last))
    return url


def write_range(reader: EpisodeReader, out: Path, first: int, last: int) -> Path:
    """Steps ``first``..``last`` (inclusive) of ``reader``'s episode as a new episode at ``out``."""
    if not 0 <= first <= last < reader.num_steps:
        raise GhostError(f"{reader.path}: step range {first}..{last} is outside its {reader.num_steps} steps")
    if out.exists():
        raise GhostError(f"{out}: already exists; delete it first to write the trimmed copy again")
    rec = reader.record
    info = dataclasses.replace(
        rec.info, episode_id=str(uuid.uuid5(_TRIM_NAMESPACE, f"{rec.episode_id}:{first}-{last}")),
        extra={**rec.info.extra, "trimmed_from": f"{rec.episode_id}:{first}-{last}"})
    return copy_episode(reader, out, info, first=first, last=last)
