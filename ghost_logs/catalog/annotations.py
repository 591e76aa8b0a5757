"""Human sub-goal annotations, kept in a JSON sidecar beside the episode: ``<episode>.annotations.json``.

Why a sidecar: the ``.mcap`` is the recording and is never rewritten (its content hash is what
splits pin); the sidecar is small, human-readable, travels with the episode when the folder is
copied, and survives any re-index because the catalog is rebuilt *from* it.

Rule: when a sidecar exists, its list *is* the episode's annotation sub-goals and replaces any
``source=annotation`` sub-goals recorded in the file (the first edit copies those in, so nothing
is lost). Sub-goals extracted from the gripper are never edited here. An annotation holds only
the step and label; its keypoints are read from the episode's ``/ee/keypoints`` at that step when
the catalog is built, so they can never disagree with the recording.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

from ghost_logs import storage
from ghost_logs.atomic import atomic_write_text
from ghost_logs.errors import CatalogError
from ghost_logs.metadata import validation_message
from ghost_logs.text import is_printable
from ghost_logs.workspace import Workspace, annotations_path, writable_sidecar

FORMAT = "ghost.annotations/1"


@dataclass(frozen=True)
class Annotation:
    step: int
    label: str
    annotator: str = ""
    edited_at: str = ""


@dataclass
class AnnotationFile:
    episode_id: str
    annotations: list[Annotation]

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "episode_id": self.episode_id,
            "annotations": [a.__dict__ for a in sorted(self.annotations, key=lambda a: a.step)],
        }


MAX_SIDECAR_BYTES = 1 << 20  # a sidecar holds a few hundred bytes; a bigger one is not ours


def read_sidecar_json(path: storage.Location, fmt: str, what: str) -> dict[str, Any]:
    """A sidecar's JSON object, checked to be of format ``fmt``; :class:`CatalogError` naming the file.

    It must be a regular file (a folder or a FIFO in its place is refused, not skipped) — or an
    object, for a URL — of at most :data:`MAX_SIDECAR_BYTES`."""
    if isinstance(path, Path) and not path.is_file():
        raise CatalogError(f"{path}: the {what} sidecar is not a regular file (a folder? a dangling link?); "
                           "delete it or put the JSON file there")
    try:
        raw = storage.read_small(path, MAX_SIDECAR_BYTES)
        if raw is None:
            raise CatalogError(f"{path}: the {what} sidecar is gone (deleted meanwhile?); run the command again")
        if len(raw) > MAX_SIDECAR_BYTES:
            raise CatalogError(f"{path}: the {what} sidecar is larger than {MAX_SIDECAR_BYTES} bytes; not a GHOST "
                               "sidecar — fix or delete it")
        data = json.loads(raw.decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise CatalogError(f"{path}: {what} sidecar is not readable JSON ({exc}); fix or delete it") from None
    if not isinstance(data, dict) or data.get("format") != fmt:
        raise CatalogError(f"{path}: not a GHOST {what} sidecar (format must be {fmt!r}); fix or delete it")
    return data


def write_sidecar_text(path: storage.Location, text: str) -> None:
    """Write a sidecar so a reader (or ``ghost index``) sees the old one or the new, never half:
    a temp file and rename locally, one PUT for an object."""
    if isinstance(path, Path):
        atomic_write_text(path, text)
    else:
        storage.put_bytes(path, text.encode("utf-8"))


def sidecar_exists(path: storage.Location) -> bool:
    """Whether anything is in a sidecar's place: locally also a folder or a dangling link (the
    read then refuses it rather than skip it); a URL: one lookup."""
    return os.path.lexists(path) if isinstance(path, Path) else storage.stat(path) is not None


def _printable(value: str) -> str:
    if not is_printable(value):
        raise ValueError("must be printable text (no newline, tab, escape or other control characters)")
    return value


Text = Annotated[str, AfterValidator(_printable)]


class _AnnotationEntry(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid")

    step: Annotated[int, Field(ge=0)]
    label: Annotated[Text, Field(min_length=1, max_length=200)]
    annotator: Text = ""
    edited_at: Text = ""


class AnnotationSidecar(BaseModel):
    """The one schema of ``<ep>.annotations.json``: strict types (a step is an integer, never
    ``10.7`` or ``true``; a label is text, never a dict), printable labels, one annotation per step."""

    model_config = ConfigDict(strict=True, extra="forbid")

    format: Literal["ghost.annotations/1"]
    episode_id: Text = ""
    annotations: list[_AnnotationEntry] = []

    @model_validator(mode="after")
    def _one_per_step(self) -> AnnotationSidecar:
        seen: set[int] = set()
        for a in self.annotations:
            if a.step in seen:
                raise ValueError(f"two annotations at step {a.step}; keep one")
            seen.add(a.step)
        return self


def parse_annotations(data: object, where: str) -> AnnotationFile:
    """An :class:`AnnotationFile` from a sidecar's JSON; :class:`CatalogError` naming ``where`` and the field."""
    try:
        doc = AnnotationSidecar.model_validate(data)
    except ValidationError as exc:
        raise CatalogError(validation_message(exc, where, max_errors=3)) from None
    return AnnotationFile(doc.episode_id, sorted((Annotation(**a.model_dump()) for a in doc.annotations),
                                                 key=lambda a: a.step))


def read_annotations(path: storage.Location) -> AnnotationFile:
    """Parse a sidecar; :class:`CatalogError` naming the file when it is not a valid one."""
    return parse_annotations(read_sidecar_json(path, FORMAT, "annotation"), str(path))


def write_annotations(path: storage.Location, doc: AnnotationFile) -> None:
    """Write atomically: a reader (or ``ghost index``) sees the old file or the new one, never half.
    What is written passes the schema first, so a label that could not be read back is refused."""
    parse_annotations(doc.to_json(), str(path))
    write_sidecar_text(path, json.dumps(doc.to_json(), indent=2) + "\n")


def annotate(
    episode: str | os.PathLike[str],
    step: int,
    label: str | None = None,
    *,
    remove: bool = False,
    move_to: int | None = None,
    annotator: str = "",
    workspace: str | os.PathLike[str] | Workspace | None = None,
) -> storage.Location:
    """Add (or relabel) the annotation at ``step``; or ``remove`` it; or move it to ``move_to``.

    Returns the sidecar path. The sidecar is written only inside ``workspace`` (without one: beside
    the episode), never for a symlinked episode (:func:`~ghost_logs.workspace.writable_sidecar`).
    A remote episode (URL) gets its sidecar as an object beside it, uploaded in one PUT.
    The episode file is opened only to learn its id, step count and recorded annotations. The
    next ``ghost index`` re-reads this episode's sub-goals.
    """
    from ghost_logs.log.reader import (
        EpisodeReader,  # the reader pulls in cv2; keep `import` of this module light
    )

    ep = storage.location(episode)
    if label is not None and not is_printable(label):
        raise CatalogError(f"--label {label!r}: a label must be printable text (no newline, tab or escape codes)")
    side = writable_sidecar(ep, annotations_path(ep), workspace)
    with EpisodeReader(ep) as r:
        episode_id = r.record.episode_id
        num_steps = r.num_steps
        recorded = [s for s in r.subgoals() if s.source == "annotation"]
    if sidecar_exists(side):
        doc = read_annotations(side)
        if doc.episode_id and doc.episode_id != episode_id:
            raise CatalogError(
                f"{side}: belongs to episode {doc.episode_id}, but {ep} is episode {episode_id}; move or delete the sidecar"
            )
    else:
        doc = AnnotationFile(episode_id, [Annotation(s.step, s.label, "recorded") for s in recorded])
    by_step = {a.step: a for a in doc.annotations}
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")

    def check_step(k: int) -> None:
        if not 0 <= k < num_steps:
            raise CatalogError(f"{ep}: step {k} is out of range; the episode has steps 0..{num_steps - 1}")

    check_step(step)
    if remove or move_to is not None:
        if step not in by_step:
            have = ", ".join(str(k) for k in sorted(by_step)) or "none"
            raise CatalogError(f"{ep}: no annotation at step {step} (annotated steps: {have}); gripper sub-goals cannot be edited")
        old = by_step.pop(step)
        if move_to is not None:
            check_step(move_to)
            if move_to in by_step:
                raise CatalogError(f"{ep}: step {move_to} already has annotation {by_step[move_to].label!r}; remove it first")
            by_step[move_to] = Annotation(move_to, label or old.label, annotator, now)
    else:
        if not label:
            raise CatalogError("give --label for a new annotation (or --remove / --move-to to edit one)")
        by_step[step] = Annotation(step, label, annotator, now)
    doc = AnnotationFile(episode_id, sorted(by_step.values(), key=lambda a: a.step))
    write_annotations(side, doc)
    return side
