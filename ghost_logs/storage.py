"""Where an episode's bytes live: a local path or an object-storage URL (``s3://bucket/key``, any
fsspec protocol), and the few operations the platform needs on either.

The one owner of remote I/O: the reader opens, the indexer lists, the recorder and the export
upload through here. ``file://`` URLs and plain paths are local and behave exactly as a path
did before. Credentials and an S3-compatible endpoint come from where the engines look
(``AWS_ACCESS_KEY_ID``/``AWS_SECRET_ACCESS_KEY``, ``AWS_ENDPOINT_URL``, ``~/.aws``, fsspec's
config and ``FSSPEC_S3_*`` variables); nothing here reads a credential.

Remote reads are range requests through fsspec's read-ahead cache: a miss fetches what was asked
plus ``READ_AHEAD`` bytes, so a walk of record headers or a sequential read of chunks is one
request per chunk, and a random read costs the record plus at most ``READ_AHEAD``. Uploads are
single PUTs or multipart uploads (s3fs: above 2 x 50 MiB parts), which S3 makes visible under
the final name only when complete; a failed multipart upload is aborted, and one left by a killed
process is aborted before the next upload of the same key.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import io
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ghost_logs.errors import GhostError

READ_AHEAD = 16 << 10   # bytes fetched beyond a miss: one request per chunk when reading in order
HASH_BLOCK = 1 << 20
SHA256_METADATA = "ghost-sha256"  # object metadata an upload sets, so indexing needs no full read
# OSError covers aiohttp/botocore connection failures as s3fs re-raises them; the rest are the
# engines' own types, named here so that no caller catches a bare Exception.
_ENGINE_ERRORS: tuple[type[BaseException], ...] = (OSError, TimeoutError)
try:
    from botocore.exceptions import BotoCoreError, ClientError

    _ENGINE_ERRORS = (*_ENGINE_ERRORS, BotoCoreError, ClientError)
except ImportError:  # pragma: no cover - s3fs brings botocore
    pass

Location = Path | str  # a local path, or a remote URL (str, protocol kept)


class StorageError(GhostError):
    """Object storage could not be reached or refused a request."""


def is_url(location: str | os.PathLike[str]) -> bool:
    """Whether ``location`` names remote storage (``s3://``, ``gs://``, ...); ``file://`` is local."""
    text = os.fspath(location)
    return "://" in text and not text.startswith("file://")


def location(value: str | os.PathLike[str]) -> Location:
    """A :class:`Path` for local paths and ``file://`` URLs, the URL text (no trailing ``/``) otherwise."""
    text = os.fspath(value)
    if text.startswith("file://"):
        return Path(text[len("file://"):])
    return text.rstrip("/") if is_url(text) else Path(text)


def join(base: Location, *parts: str) -> Location:
    """``base / parts`` for either kind of location."""
    if isinstance(base, Path):
        return base.joinpath(*parts)
    return "/".join([base.rstrip("/"), *(p.strip("/") for p in parts)])


def filesystem(url: str) -> tuple[Any, str]:
    """(fsspec filesystem, path inside it) for ``url``; listings are never served from a cache."""
    import fsspec

    try:
        fs, path = fsspec.core.url_to_fs(url, use_listings_cache=False)
    except (ImportError, ValueError) as exc:
        raise StorageError(f"{url}: no storage engine for this URL ({exc}); install s3fs for s3://") from None
    return fs, path


def failure(url: str, what: str, exc: BaseException) -> StorageError:
    """One line for a failed remote operation: which URL, what was attempted, the engine's reason."""
    reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return StorageError(f"{url}: {what} failed ({type(exc).__name__}: {reason}); check the endpoint "
                        "(AWS_ENDPOINT_URL), the credentials and the bucket, then run the command again")


@dataclass(frozen=True)
class Stat:
    size_bytes: int
    mtime_ns: int      # local: st_mtime_ns; remote: a version stamp from LastModified and the ETag
    etag: str = ""     # remote only: the object's ETag


def _remote_stat(info: dict[str, Any]) -> Stat:
    """S3 gives LastModified to the whole second, so two writes within a second (same size) would
    look alike: the stamp's sub-second digits are a hash of the ETag instead, which makes every
    rule that compares (size, mtime_ns) compare the ETag too, without another catalog column."""
    modified = info.get("LastModified") or info.get("mtime") or info.get("updated")
    if isinstance(modified, str):
        modified = _dt.datetime.fromisoformat(modified.replace("Z", "+00:00"))
    seconds = int(modified.timestamp()) if isinstance(modified, _dt.datetime) else 0
    etag = str(info.get("ETag") or info.get("etag") or "").strip('"')
    stamp = int.from_bytes(hashlib.sha256(etag.encode()).digest()[:8], "little") % 1_000_000_000
    return Stat(int(info.get("size") or 0), seconds * 1_000_000_000 + stamp, etag)


def stat(where: Location) -> Stat | None:
    """Size and modification time of a regular file / object; None when there is none."""
    if isinstance(where, Path):
        try:
            st = where.stat()
        except (FileNotFoundError, NotADirectoryError):
            return None
        return Stat(st.st_size, st.st_mtime_ns) if where.is_file() else None
    fs, path = filesystem(where)
    try:
        info = fs.info(path)
    except FileNotFoundError:
        return None
    except _ENGINE_ERRORS as exc:
        raise failure(where, "looking up the object", exc) from None
    return _remote_stat(info) if info.get("type") == "file" else None


def list_files(url: str, suffix: str) -> dict[str, Stat]:
    """``{url: Stat}`` of every object under ``url`` whose name ends in ``suffix``: one listing
    (paged by the engine), no per-object request."""
    fs, path = filesystem(url)
    protocol = url.split("://", 1)[0]
    try:
        found = fs.find(path, detail=True)
    except FileNotFoundError:
        return {}
    except _ENGINE_ERRORS as exc:
        raise failure(url, "listing", exc) from None
    return {f"{protocol}://{name}": _remote_stat(info) for name, info in sorted(found.items())
            if name.endswith(suffix) and info.get("type") == "file"}


class RangeReader(io.RawIOBase):
    """A seekable read-only view of a remote object by range requests. ``bytes_fetched`` /
    ``requests`` count what went over the network.

    It keeps the last ``MAX_REGIONS`` fetched ranges (the file's head, its summary and the chunk
    in use stay cached together). A miss fetches exactly what was asked, plus ``read_ahead``
    bytes when it starts at or just after the previous fetch (a sequential read)."""

    MAX_REGIONS = 4

    def __init__(self, url: str, read_ahead: int = READ_AHEAD) -> None:
        super().__init__()
        self.url = url
        self._fs, self._path = filesystem(url)
        st = stat(url)
        if st is None:
            raise FileNotFoundError(url)
        self.size = st.size_bytes
        self._pos = 0
        self._read_ahead = read_ahead
        self._regions: list[tuple[int, bytes]] = []  # (start, bytes), most recent last
        self._last_end = -1
        self.bytes_fetched = 0
        self.requests = 0

    def _fetch(self, start: int, end: int) -> bytes:
        try:
            data = self._fs.cat_file(self._path, start=start, end=end)
        except _ENGINE_ERRORS as exc:
            raise failure(self.url, f"reading bytes {start}..{end}", exc) from None
        self.requests += 1
        self.bytes_fetched += len(data)
        return data

    def _get(self, start: int, end: int) -> bytes:
        for i, (r0, data) in enumerate(self._regions):
            if r0 <= start and end <= r0 + len(data):
                self._regions.append(self._regions.pop(i))
                return data[start - r0:end - r0]
        # the tail of a cached region that the read begins in need not be fetched again
        head = next((data[start - r0:] for r0, data in self._regions if r0 <= start < r0 + len(data)), b"")
        at = start + len(head)
        sequential = self._last_end <= at <= self._last_end + self._read_ahead
        data = self._fetch(at, min(self.size, end + (self._read_ahead if sequential else 0)))
        self._last_end = at + len(data)
        self._regions = [*self._regions, (at, data)][-self.MAX_REGIONS:]
        return (head + data)[: end - start]

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._pos, io.SEEK_END: self.size}[whence]
        self._pos = max(0, base + offset)
        return self._pos

    def tell(self) -> int:
        return self._pos

    def read(self, size: int | None = -1) -> bytes:
        end = self.size if size is None or size < 0 else min(self.size, self._pos + size)
        if end <= self._pos:
            return b""
        data = self._get(self._pos, end)
        self._pos += len(data)
        return data

    def readinto(self, b: bytearray | memoryview) -> int:  # type: ignore[override]
        data = self.read(len(b))
        b[: len(data)] = data
        return len(data)


def open_read(where: Location) -> io.RawIOBase | io.BufferedReader:
    """A seekable binary reader of a local file or a remote object (:class:`RangeReader`)."""
    if isinstance(where, Path):
        return open(where, "rb")  # noqa: SIM115 - the caller closes it
    return RangeReader(where)


def sha256_of(where: Location) -> str:
    """sha256 of the whole file or object, streamed (a remote object is read in full)."""
    h = hashlib.sha256()
    with open_read(where) as f:
        while block := f.read(HASH_BLOCK):
            h.update(block)
    return h.hexdigest()


def recorded_sha256(url: str) -> str | None:
    """The sha256 an upload by :func:`publish` stored in the object's metadata (one HEAD request)."""
    fs, path = filesystem(url)
    try:
        meta = fs.metadata(path) if hasattr(fs, "metadata") else {}
    except FileNotFoundError:
        return None
    except _ENGINE_ERRORS as exc:
        raise failure(url, "reading the object's metadata", exc) from None
    value = str(meta.get(SHA256_METADATA, ""))
    return value if len(value) == 64 else None


def abort_stale_uploads(url: str) -> int:
    """Abort multipart uploads left unfinished under ``url``'s key (a killed upload); how many."""
    fs, path = filesystem(url)
    if not hasattr(fs, "list_multipart_uploads"):
        return 0
    bucket, key = path.split("/", 1)
    try:
        uploads = [u for u in fs.list_multipart_uploads(bucket) if u.get("Key") == key]
        for u in uploads:
            fs.call_s3("abort_multipart_upload", Bucket=bucket, Key=key, UploadId=u["UploadId"])
    except _ENGINE_ERRORS as exc:
        raise failure(url, "cleaning up unfinished uploads", exc) from None
    return len(uploads)


MIN_PART_BYTES = 5 << 20  # S3's smallest multipart part


def publish(local: Path, url: str, *, callback: Any = None, part_bytes: int | None = None) -> str:
    """Upload ``local`` to ``url`` so the object appears whole or not at all; the sha256 of the
    bytes goes into the object's metadata. A file of at least 2 x ``part_bytes`` (default 50 MiB,
    at least 5 MiB) goes up in parts. The local file is never removed here. Returns the sha256."""
    try:
        return _put(local, url, callback, part_bytes)
    except StorageError as exc:
        raise StorageError(f"{exc}; the local copy is kept at {local}") from None


def build_and_publish(url: str, build: Callable[[Path], object]) -> None:
    """``build(local)`` writes the object for ``url`` to a local temp file, which is uploaded whole
    and removed with its folder. A failed build leaves nothing behind; a failed upload keeps the
    local file, which its error names."""
    tmp = Path(tempfile.mkdtemp(prefix="ghost-upload-"))
    local = tmp / name_of(url)
    try:
        build(local)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    publish(local, url)
    shutil.rmtree(tmp, ignore_errors=True)


def _put(local: Path, url: str, callback: Any = None, part_bytes: int | None = None) -> str:
    """:func:`publish` without the note on the local copy (callers that own it say what became of it)."""
    from fsspec.callbacks import DEFAULT_CALLBACK

    digest = sha256_of(local)
    fs, path = filesystem(url)
    abort_stale_uploads(url)
    extra: dict[str, Any] = {}
    if type(fs).__name__ == "S3FileSystem":
        extra = {"Metadata": {SHA256_METADATA: digest}}
        if part_bytes is not None:
            extra["chunksize"] = max(part_bytes, MIN_PART_BYTES)
    try:
        fs.put_file(str(local), path, callback=callback or DEFAULT_CALLBACK, **extra)
    except _ENGINE_ERRORS as exc:
        raise failure(url, "uploading", exc) from None
    return digest


def publish_tree(local_dir: Path, url: str, *, last: str | None = None) -> list[str]:
    """Upload every file under ``local_dir`` to the same relative keys under ``url``; the file at
    relative path ``last`` (what marks the tree complete) goes up after all the others. On a failed
    upload the objects this call put up are deleted again and the error says whether that worked;
    the local files are left to the caller."""
    files = sorted((q for q in local_dir.rglob("*") if q.is_file()),
                   key=lambda q: (q.relative_to(local_dir).as_posix() == last, q.relative_to(local_dir).as_posix()))
    out: list[str] = []
    for p in files:
        target = str(join(url, p.relative_to(local_dir).as_posix()))
        try:
            _put(p, target)
        except StorageError as exc:
            raise StorageError(f"{exc}; {_roll_back(url, out)}") from None
        out.append(target)
    return out


def _roll_back(url: str, uploaded: list[str]) -> str:
    """Delete ``uploaded`` (a failed tree upload); says what became of them."""
    left = []
    for u in uploaded:
        try:
            delete(u)
        except StorageError:
            left.append(u)
    if left:
        return (f"{len(left)} of the {len(uploaded)} object(s) uploaded before it could not be deleted and are "
                f"still under {url} (incomplete: delete them, e.g. `aws s3 rm --recursive {url}`, or use a new prefix)")
    return f"the {len(uploaded)} object(s) uploaded before it were deleted, so {url} can be used again"


def download_tree(url: str, local_dir: Path) -> list[Path]:
    """Every object under ``url`` into ``local_dir`` (which must not exist) at the same relative
    paths: one listing, one GET per object, into a temporary folder renamed into place, so a
    failed download leaves no half folder. Returns the files; none when nothing is under ``url``."""
    base = url.rstrip("/") + "/"
    listed = [u for u in list_files(url, "") if u.startswith(base)]
    if not listed:
        return []
    tmp = local_dir.with_name(f".{local_dir.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    fs, _ = filesystem(url)
    try:
        for u in listed:
            dest = tmp / u[len(base):]
            dest.parent.mkdir(parents=True, exist_ok=True)
            fs.get_file(filesystem(u)[1], str(dest))
        os.rename(tmp, local_dir)
    except _ENGINE_ERRORS as exc:
        raise failure(url, f"downloading into {local_dir}", exc) from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return [local_dir / u[len(base):] for u in listed]


def remove_tree(url: str) -> None:
    """Delete every object under ``url`` (an export being replaced)."""
    fs, path = filesystem(url)
    try:
        if fs.exists(path):
            fs.rm(path, recursive=True)
    except _ENGINE_ERRORS as exc:
        raise failure(url, "deleting", exc) from None


def name_of(where: Location) -> str:
    """The last part of a path or URL (``ep.mcap``)."""
    return where.name if isinstance(where, Path) else where.rstrip("/").rsplit("/", 1)[-1]


def sibling(where: Location, name: str) -> Location:
    """The file or object called ``name`` in the same folder / prefix as ``where``."""
    if isinstance(where, Path):
        return where.with_name(name)
    return f"{where.rsplit('/', 1)[0]}/{name}"


def read_small(where: Location, limit: int) -> bytes | None:
    """The whole of a small file or object, or None when there is none; at most ``limit`` + 1
    bytes are read, so the caller can refuse a bigger one."""
    if isinstance(where, Path):
        try:
            with open(where, "rb") as f:
                return f.read(limit + 1)
        except FileNotFoundError:
            return None
    fs, path = filesystem(where)
    try:
        return fs.cat_file(path, start=0, end=limit + 1)
    except FileNotFoundError:
        return None
    except _ENGINE_ERRORS as exc:
        raise failure(where, "reading", exc) from None


def put_bytes(url: str, data: bytes) -> None:
    """Write a small object in one PUT: readers see the old object or the new one, never a part."""
    fs, path = filesystem(url)
    try:
        fs.pipe_file(path, data)
    except _ENGINE_ERRORS as exc:
        raise failure(url, "uploading", exc) from None


def copy_object(src: str, dst: str) -> None:
    """Server-side copy ``src`` -> ``dst`` (metadata, the recorded sha256 included, kept); ``dst``
    appears whole or not at all, as any S3 write."""
    fs, path = filesystem(src)
    try:
        fs.copy(path, filesystem(dst)[1])
    except _ENGINE_ERRORS as exc:
        raise failure(src, f"copying to {dst}", exc) from None


def delete(url: str) -> None:
    """Delete one object; one that is already gone is no error."""
    fs, path = filesystem(url)
    try:
        fs.rm_file(path)
    except FileNotFoundError:
        pass
    except _ENGINE_ERRORS as exc:
        raise failure(url, "deleting", exc) from None


def cache_dir(url: str) -> Path:
    """The local folder that holds what a remote workspace keeps locally (its catalog, its splits):
    ``$GHOST_CACHE/remote/<url as a folder name>``, ``$GHOST_CACHE`` defaulting to ``~/.cache/ghost``."""
    root = Path(os.environ.get("GHOST_CACHE") or Path.home() / ".cache" / "ghost")
    name = url.replace("://", "/").strip("/")
    return root / "remote" / name
