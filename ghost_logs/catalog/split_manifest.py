"""The one reader and writer of split files, checked whenever one is read.

A split is a header ``splits/<name>.json`` (``ghost.split/2``: predicate, parameters, seed, counts,
versions, and the sha256 of the body) and a body ``splits/<name>.<sha256[:16]>.parquet`` with one
row per episode (:data:`BODY_SCHEMA`, sorted by episode id). Files of ``ghost.split/1`` carry the
episode list inline in the JSON and still load. Everything that reads a split (``split
show|check|list``, training, exports, the dashboards, the catalog's ``splits`` table) goes through
:func:`read_manifest`.

A split file may come from someone else (a workspace is copied, synced, downloaded with a data
set), so nothing in it is trusted before the checks passed: strict types (no ``"3"`` for 3, no
``true`` for 1), every entry with its episode id, path and content hash, each episode once (so
train and val are disjoint), the header's counts equal to the entries' counts, and a body whose
bytes hash to what its header says. Unknown header keys are kept, so files written by a later
version still load. Errors are one line naming the file and the field
(``splits/a.json: episodes.3.sha256: required``).
"""

from __future__ import annotations

import hashlib
import io
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import polars as pl
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ghost_logs.atomic import atomic_write_bytes, atomic_write_text
from ghost_logs.errors import CatalogError
from ghost_logs.metadata import validation_message

FORMAT = "ghost.split/2"
FORMAT_V1 = "ghost.split/1"  # the episode list inline in the JSON: read, never written
MAX_ERRORS = 3  # a file with 10,000 bad entries still gives one readable line
PARTS = ("train", "val")

# One row per episode: what the catalog said about its file when the split was made.
BODY_SCHEMA: dict[str, pl.DataType] = {
    "episode_id": pl.Utf8(), "path": pl.Utf8(), "sha256": pl.Utf8(), "size_bytes": pl.Int64(),
    "mtime_ns": pl.Int64(), "annotations_sha256": pl.Utf8(), "task": pl.Utf8(), "embodiment": pl.Utf8(),
    "kind": pl.Utf8(), "num_steps": pl.Int64(), "split": pl.Utf8(),
}
_REQUIRED = ("episode_id", "path", "sha256", "size_bytes", "mtime_ns", "num_steps", "split")
_HEX64 = r"^[0-9a-f]{64}$"  # Rust regex (pydantic and Polars): `$` is the end of the text
_BODY_FILE = r"[A-Za-z0-9][A-Za-z0-9._-]{0,200}\.[0-9a-f]{16}\.parquet"


Sha256 = Annotated[str, Field(pattern=_HEX64)]
PathText = Annotated[str, Field(pattern=r"^[^\x00]+$")]  # non-empty, no NUL
Count = Annotated[int, Field(ge=0)]


class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="allow")


class Entry(_Strict):
    """One frozen episode of a ``ghost.split/1`` file (a row of :data:`BODY_SCHEMA`)."""

    episode_id: Annotated[str, Field(min_length=1)]
    path: PathText
    sha256: Sha256
    size_bytes: Count
    mtime_ns: int
    annotations_sha256: Sha256 | None
    task: str | None
    embodiment: str | None
    kind: str | None
    num_steps: Count
    split: Literal["train", "val"]


class PartCounts(_Strict):
    train: Count
    val: Count


class Counts(_Strict):
    total: Count
    train: Count
    val: Count
    by_task: dict[str, PartCounts]
    by_embodiment: dict[str, PartCounts]


class CatalogStamp(_Strict):
    schema_version: int
    updated_at: str
    software_version: str


class Body(_Strict):
    file: Annotated[str, Field(pattern=f"^{_BODY_FILE}$")]  # a name beside the header, never a path
    sha256: Sha256
    rows: Count


class Header(_Strict):
    format: Literal["ghost.split/2"]
    name: str
    created_at: str
    predicate: str
    params: dict[str, Any]
    val_frac: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)]
    seed: Annotated[int, Field(ge=0, lt=2**63)]  # numpy seeds are non-negative; the catalog stores BIGINT
    stratify: str | None
    catalog: CatalogStamp
    software_version: str
    counts: Counts
    body: Body


class ManifestV1(Header):
    format: Literal["ghost.split/1"]  # type: ignore[assignment]
    body: None = None  # type: ignore[assignment]
    episodes: list[Entry]


@dataclass(frozen=True)
class Manifest:
    """A split as read (or written): its header, its episodes, and the sha256 of the header's bytes
    (which pins the body through the body's hash: the manifest a run trains from)."""

    header: dict[str, Any]          # the JSON header; a ghost.split/1 file's without "episodes"
    episodes: pl.DataFrame          # BODY_SCHEMA, one row per episode
    sha256: str
    entries: list[dict[str, Any]] | None = None  # a ghost.split/1 file's entries as listed (unknown keys kept)


# --------------------------------------------------------------------------- counting
def frame_counts(episodes: pl.DataFrame) -> dict[str, Any]:
    """Train/val counts in total, per task and per embodiment (a null counts as ``"None"``)."""
    def count(key: str) -> dict[str, dict[str, int]]:
        g = episodes.group_by(pl.col(key).fill_null("None"), "split").len()
        out: dict[str, dict[str, int]] = {}
        for k, part, n in sorted(g.iter_rows()):
            out.setdefault(k, {"train": 0, "val": 0})[part] = n
        return out

    n_val = int((episodes["split"] == "val").sum())
    return {"total": episodes.height, "train": episodes.height - n_val, "val": n_val,
            "by_task": count("task"), "by_embodiment": count("embodiment")}


def _each_episode_once(episodes: pl.DataFrame) -> None:
    for key in ("episode_id", "path", "sha256"):
        dup = episodes.filter(pl.col(key).is_duplicated())
        if dup.height:
            value = dup[key][0]
            parts = dup.filter(pl.col(key) == value)["split"].to_list()
            where = f"in {parts[0]} twice" if parts[0] == parts[1] else "in train and val"
            raise ValueError(f"episodes: {key} {value!r} is listed {where}; an episode belongs to one part "
                             "of a split, once — re-create the split")


def _check_counts(header: dict[str, Any], episodes: pl.DataFrame) -> None:
    want = frame_counts(episodes)
    differ = next((k for k in want if header["counts"].get(k) != want[k]), None)
    if differ is not None:
        raise ValueError(f"counts.{differ} disagrees with the episodes listed (edited by hand?); re-create the split")


# --------------------------------------------------------------------------- the body's rows
def _body_problem(df: pl.DataFrame) -> str | None:
    """The first defect of a body frame (``episodes.ROW.COLUMN: what``), None when it is sound.
    A file from someone else: the same rules as :class:`Entry`, checked column-wise."""
    for col, dtype in BODY_SCHEMA.items():
        if col not in df.columns:
            return f"episodes.{col}: required column missing"
        if df.schema[col] != dtype:
            return f"episodes.{col}: column is {df.schema[col]}, expected {dtype}"
    checks = [(c, pl.col(c).is_null(), "required") for c in _REQUIRED] + [
        ("episode_id", pl.col("episode_id").str.len_bytes() == 0, "empty"),
        ("path", (pl.col("path").str.len_bytes() == 0) | pl.col("path").str.contains("\x00", literal=True),
         "empty or holds a NUL"),
        ("sha256", ~pl.col("sha256").str.contains(_HEX64), "not 64 lowercase hex digits"),
        ("annotations_sha256", ~pl.col("annotations_sha256").str.contains(_HEX64), "not 64 lowercase hex digits"),
        ("size_bytes", pl.col("size_bytes") < 0, "negative"),
        ("num_steps", pl.col("num_steps") < 0, "negative"),
        ("split", ~pl.col("split").is_in(PARTS), "not 'train' or 'val'"),
    ]
    bad = df.select(pl.arg_where(expr.fill_null(False)).first().alias(str(i)) for i, (_, expr, _) in enumerate(checks))
    for i, (col, _, what) in enumerate(checks):
        row = bad[str(i)][0]
        if row is not None:
            return f"episodes.{row}.{col}: {what}"
    return None


def _v1_frame(path: Path, entries: list[dict[str, Any]]) -> pl.DataFrame:
    try:
        return pl.DataFrame(entries, schema=BODY_SCHEMA)
    except (OverflowError, pl.exceptions.PolarsError) as exc:  # an integer beyond 64 bits
        raise CatalogError(f"{path}: episodes: {str(exc).splitlines()[0]}; re-create the split") from None


# --------------------------------------------------------------------------- reading
def read_manifest(path: Path) -> Manifest:
    """The split file at ``path`` (a header and its body, or a ``ghost.split/1`` file), checked.
    ``FileNotFoundError`` (no header) passes through; anything else wrong is :class:`CatalogError`."""
    raw = path.read_bytes()
    try:
        return _parse(path, raw)
    except FileNotFoundError:  # the body went: a concurrent re-create replaced the pair; read the new one
        again = path.read_bytes()
        if again == raw:
            raise CatalogError(f"{path}: its body {_body_name(raw)} is missing; re-create the split") from None
        return _parse(path, again)


def _body_name(raw: bytes) -> str:
    try:
        return str(json.loads(raw)["body"]["file"])
    except (ValueError, KeyError, TypeError):
        return "?"


def _parse(path: Path, raw: bytes) -> Manifest:
    sha = hashlib.sha256(raw).hexdigest()
    data = _json(path, raw)
    if not isinstance(data, dict) or data.get("format") not in (FORMAT, FORMAT_V1):
        raise CatalogError(f"{path}: not a GHOST split file (format must be {FORMAT!r} or {FORMAT_V1!r})")
    model = ManifestV1 if data["format"] == FORMAT_V1 else Header
    try:
        model.model_validate(data)
    except ValidationError as exc:
        raise CatalogError(validation_message(exc, str(path), max_errors=MAX_ERRORS)) from None
    entries = data.pop("episodes", None)
    episodes = _v1_frame(path, entries) if entries is not None else _read_body(path, data["body"])
    try:  # on the plain data, which the schema has just checked
        _each_episode_once(episodes)
        _check_counts(data, episodes)
    except ValueError as exc:
        raise CatalogError(f"{path}: {exc}") from None
    return Manifest(data, episodes, sha, entries)


def _json(path: Path, raw: bytes) -> object:
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:  # json.JSONDecodeError
        raise CatalogError(f"{path}: split file is not readable JSON ({exc}); fix or delete it") from None
    except RecursionError:
        raise CatalogError(f"{path}: split file nests too deeply to be a split; fix or delete it") from None


def _read_body(header_path: Path, body: dict[str, Any]) -> pl.DataFrame:
    path = header_path.with_name(body["file"])
    raw = path.read_bytes()  # FileNotFoundError: read_manifest decides
    got = hashlib.sha256(raw).hexdigest()
    if got != body["sha256"]:
        raise CatalogError(f"{path}: the split body's sha256 is {got[:16]}…, its header {header_path.name} says "
                           f"{body['sha256'][:16]}… (changed or half-copied); re-create the split")
    try:
        df = pl.read_parquet(io.BytesIO(raw))
    except Exception as exc:  # noqa: BLE001 - Polars raises many kinds for a bad file; each is one line here
        raise CatalogError(f"{path}: split body is not readable Parquet ({str(exc).splitlines()[0]})") from None
    problem = _body_problem(df) or (None if df.height == body["rows"] else
                                    f"holds {df.height} rows, its header says {body['rows']}")
    if problem:
        raise CatalogError(f"{path}: {problem}; re-create the split")
    return df.select(list(BODY_SCHEMA))


# --------------------------------------------------------------------------- writing
def header_text(header: dict[str, Any]) -> str:
    """The header as written: indented JSON (readable, diff-friendly), one trailing newline."""
    return json.dumps(header, indent=1) + "\n"


def write_manifest(path: Path, header: dict[str, Any], episodes: pl.DataFrame) -> Manifest:
    """Write the split ``path`` (``splits/<name>.json``) and its body; returns it as written.

    The body goes first, to a name of its own hash (so the split it replaces stays whole), then the
    header, atomically: an interrupted write leaves the old pair (and at most a stray body, removed
    by the next write of this split). ``header`` gets its ``body`` entry here."""
    body = episodes.select(pl.col(c).cast(t) for c, t in BODY_SCHEMA.items())
    buf = io.BytesIO()
    body.write_parquet(buf, compression="zstd", compression_level=1, statistics=False)  # level 1: 2x faster, 7% larger
    raw = buf.getvalue()
    sha = hashlib.sha256(raw).hexdigest()
    name = f"{path.stem}.{sha[:16]}.parquet"
    atomic_write_bytes(path.with_name(name), raw)
    header = {**header, "body": {"file": name, "sha256": sha, "rows": body.height}}
    text = header_text(header)
    atomic_write_text(path, text)
    stale = re.compile(re.escape(path.stem) + r"\.[0-9a-f]{16}\.parquet")
    for old in path.parent.iterdir():
        if old.name != name and stale.fullmatch(old.name):
            old.unlink(missing_ok=True)
    return Manifest(header, body, hashlib.sha256(text.encode("utf-8")).hexdigest())
