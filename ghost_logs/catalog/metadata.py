"""Outcome and metadata corrections, kept in a JSON sidecar beside the episode: ``<ep>.meta.json``.

An imported episode often has no outcome at recording time (who knew, while teleoperating, that
the mug would slip?), and a task name can be wrong. The ``.mcap`` is never rewritten (its hash is
what splits pin); this sidecar, like the annotation sidecar, says what to show instead, and the
catalog is rebuilt *from* it, so a correction survives every re-index (``ghost index --full``
included). Only the keys a user set are stored; the rest keep the recorded values.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, ValidationError

from ghost_logs import storage
from ghost_logs.catalog.annotations import read_sidecar_json, sidecar_exists, write_sidecar_text
from ghost_logs.errors import CatalogError
from ghost_logs.metadata import MetadataSpec, OutcomeSpec, validation_message
from ghost_logs.text import is_printable
from ghost_logs.workspace import Workspace, meta_path, writable_sidecar

FORMAT = "ghost.episode-meta/1"


@dataclass
class EpisodeMeta:
    episode_id: str
    outcome: dict[str, Any] = field(default_factory=dict)    # set keys of OutcomeSpec only
    metadata: dict[str, Any] = field(default_factory=dict)   # set keys of MetadataSpec only
    editor: str = ""
    edited_at: str = ""

    def overrides(self) -> dict[str, Any]:
        """``episodes`` columns this sidecar replaces (outcome and metadata columns share their names)."""
        return {**self.metadata, **self.outcome}

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "episode_id": self.episode_id, "outcome": self.outcome, "metadata": self.metadata,
                "editor": self.editor, "edited_at": self.edited_at}


def _validated(data: Mapping[str, Any], where: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """The set outcome and metadata keys, validated strictly (``"yes"`` or ``0`` is no ``success``)
    and printable (a sidecar's text is printed by every listing)."""
    try:
        outcome = OutcomeSpec.model_validate(data.get("outcome", {}), strict=True)
        metadata = MetadataSpec.model_validate(data.get("metadata", {}), strict=True)
    except ValidationError as exc:
        raise CatalogError(validation_message(exc, where, max_errors=3)) from None
    out, meta = outcome.model_dump(exclude_unset=True), metadata.model_dump(exclude_unset=True)
    for part, values in (("outcome", out), ("metadata", meta)):
        for key, value in values.items():
            texts = value if isinstance(value, list) else [value]
            if any(isinstance(t, str) and not is_printable(t) for t in texts):
                raise CatalogError(f"{where}: {part}.{key}: must be printable text (no newline, tab, "
                                   "escape or other control characters)")
    return out, meta


class _MetaSidecar(BaseModel):
    """The one schema of ``<ep>.meta.json``'s envelope; ``outcome`` and ``metadata`` are checked
    against :class:`~ghost_logs.metadata.OutcomeSpec` / ``MetadataSpec`` by :func:`_validated`."""

    model_config = ConfigDict(strict=True, extra="forbid")

    format: Literal["ghost.episode-meta/1"]
    episode_id: str = ""
    outcome: dict[str, Any] = {}
    metadata: dict[str, Any] = {}
    editor: str = ""
    edited_at: str = ""


def read_episode_meta(path: storage.Location) -> EpisodeMeta:
    """Parse a sidecar; :class:`CatalogError` naming the file when it is not a valid one."""
    data = read_sidecar_json(path, FORMAT, "metadata")
    try:
        env = _MetaSidecar.model_validate(data)
    except ValidationError as exc:
        raise CatalogError(validation_message(exc, str(path), max_errors=3)) from None
    outcome, metadata = _validated(data, str(path))
    for key, value in (("episode_id", env.episode_id), ("editor", env.editor), ("edited_at", env.edited_at)):
        if not is_printable(value):
            raise CatalogError(f"{path}: {key}: must be printable text (no newline, tab, escape or "
                               "other control characters)")
    return EpisodeMeta(env.episode_id, outcome, metadata, env.editor, env.edited_at)


def set_episode_meta(
    episode: str | os.PathLike[str],
    *,
    outcome: Mapping[str, Any] | None = None,
    metadata: Mapping[str, Any] | None = None,
    clear: bool = False,
    editor: str = "",
    workspace: str | os.PathLike[str] | Workspace | None = None,
) -> storage.Location:
    """Set (merge into the sidecar) an episode's outcome keys and metadata keys; returns the sidecar.

    ``outcome`` keys: success, steps_completed, steps_total, score, failure_reason; ``metadata``
    keys: task, instruction, operator, variant, objects. ``clear`` drops earlier corrections first.
    The next ``ghost index`` shows them in the catalog. The sidecar is written only inside
    ``workspace`` (without one: beside the episode), never for a symlinked episode; beside a
    remote episode it is an object, uploaded in one PUT.
    """
    from ghost_logs.log.reader import EpisodeReader  # cv2; keep importing this module light

    ep = storage.location(episode)
    side = writable_sidecar(ep, meta_path(ep), workspace)
    with EpisodeReader(ep) as r:
        episode_id = r.record.episode_id
    doc = read_episode_meta(side) if not clear and sidecar_exists(side) else EpisodeMeta(episode_id)
    if doc.episode_id and doc.episode_id != episode_id:
        raise CatalogError(f"{side}: belongs to episode {doc.episode_id}, but {ep} is episode {episode_id}; "
                           "move or delete the sidecar")
    merged = {"outcome": {**doc.outcome, **(outcome or {})}, "metadata": {**doc.metadata, **(metadata or {})}}
    if not (outcome or metadata or clear):
        raise CatalogError("nothing to set; give an outcome (--success/--failure, --score, ...) or metadata "
                           "(--task, --instruction, ...)")
    out, meta = _validated(merged, f"{ep}")
    if not is_printable(editor):
        raise CatalogError(f"--editor {editor!r}: must be printable text (no newline, tab or escape)")
    doc = EpisodeMeta(episode_id, out, meta, editor, _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"))
    write_sidecar_text(side, json.dumps(doc.to_json(), indent=2) + "\n")
    return side


def episode_overrides(episode: Path | str, episode_id: str) -> dict[str, Any]:
    """The ``episodes`` columns the episode's sidecar overrides (``{}`` without one)."""
    side = meta_path(episode)
    if not sidecar_exists(side):
        return {}
    doc = read_episode_meta(side)
    if doc.episode_id and doc.episode_id != episode_id:
        raise CatalogError(f"{side}: metadata is for episode {doc.episode_id}, not {episode_id}; move or delete "
                           "the sidecar")
    return doc.overrides()
