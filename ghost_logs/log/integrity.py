"""Every byte a reader uses is verified: footer and summary CRC, chunk CRCs, attachment CRCs, the
data-section CRC, and every length bounded by the file.

The ``mcap`` library validates chunk CRCs only when asked, skips a chunk whose CRC field is 0,
never checks attachment CRCs, and trusts any length field up to 4 GiB. GHOST episodes are always
written with every CRC, so here a missing (0) CRC is refused like a wrong one, each chunk record
is cross-checked against its (summary-verified) chunk index, and no length may exceed the file.
Anything else becomes a :class:`LogFormatError` naming the file and what is broken.

What each check covers:

* summary CRC (footer): schemas, channels, statistics, chunk / attachment / metadata indexes;
* chunk CRC: every message, schema and channel record inside the chunk;
* attachment CRC: the step clock;
* the record's own ``record_crc32`` (:mod:`ghost_logs.log.records`): the episode record, which
  MCAP metadata records carry no CRC for;
* data-section CRC (:func:`file_digest`): every byte before the summary, message indexes
  included — the full check ``ghost logs check`` and ``ghost index`` run.
"""

from __future__ import annotations

import bisect
import hashlib
import heapq
import io
import struct
import zlib
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Chunk, ChunkIndex, Message, Metadata, Schema
from mcap.summary import Summary

from ghost_logs.errors import LogFormatError

MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER, OP_CHUNK, OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 0x02, 0x06, 0x09, 0x0C, 0x0F
FOOTER_RECORD_SIZE = 1 + 8 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc
DATA_END_RECORD_SIZE = 1 + 8 + 4
# A chunk never decompresses to more than this (the writer cuts chunks at ~1 MiB): bounds memory
# whatever a damaged length field says.
MAX_CHUNK_BYTES = 1 << 30
# Exceptions the mcap/zstd/struct layers raise on damaged bytes; all become LogFormatError.
DAMAGE_ERRORS: tuple[type[BaseException], ...] = (
    McapError, ValueError, KeyError, EOFError, AssertionError, IndexError, struct.error, OverflowError,
    UnicodeDecodeError, MemoryError, TypeError, zlib.error,
)
try:  # zstandard raises its own error type for a damaged frame
    import zstandard

    DAMAGE_ERRORS = (*DAMAGE_ERRORS, zstandard.ZstdError)
except ImportError:  # pragma: no cover - zstandard comes with mcap's zstd support
    zstandard = None  # type: ignore[assignment]


@dataclass(frozen=True)
class Footer:
    summary_start: int
    summary_offset_start: int
    summary_crc: int
    offset: int  # where the footer record starts


def read_footer(f: BinaryIO, size: int, path: Path) -> Footer:
    """The footer, checked: magic at both ends, summary start inside the file, summary CRC present."""
    if size < 2 * len(MAGIC) + FOOTER_RECORD_SIZE:
        raise LogFormatError(f"{path}: {size} bytes is too short for a closed MCAP file")
    f.seek(size - len(MAGIC) - FOOTER_RECORD_SIZE)
    tail = f.read(FOOTER_RECORD_SIZE + len(MAGIC))
    if tail[-len(MAGIC):] != MAGIC or tail[0] != OP_FOOTER or struct.unpack_from("<Q", tail, 1)[0] != 20:
        raise LogFormatError(f"{path}: no valid footer (the file is truncated, or its writer never closed it)")
    start, offset_start, crc = struct.unpack_from("<QQI", tail, 9)
    footer_at = size - len(MAGIC) - FOOTER_RECORD_SIZE
    if not len(MAGIC) + DATA_END_RECORD_SIZE <= start <= footer_at:
        raise LogFormatError(f"{path}: the footer's summary offset {start} lies outside the file; it is damaged")
    if offset_start and not start <= offset_start <= footer_at:
        raise LogFormatError(f"{path}: the footer's summary-offset section {offset_start} lies outside the summary")
    if crc == 0:
        raise LogFormatError(f"{path}: the summary has no CRC; GHOST episodes are written with one (damaged footer?)")
    return Footer(start, offset_start, crc, footer_at)


def verify_summary_crc(f: BinaryIO, footer: Footer, path: Path) -> None:
    """CRC32 of the summary section through the footer's ``summary_offset_start`` field."""
    f.seek(footer.summary_start)
    data = f.read(footer.offset + 1 + 8 + 16 - footer.summary_start)
    if zlib.crc32(data) != footer.summary_crc:
        raise LogFormatError(f"{path}: summary CRC mismatch: the indexes at the end of the file are damaged")


def _read_record(f: BinaryIO, offset: int, opcode: int, length: int | None, size: int, path: Path,
                 what: str) -> bytes | memoryview:
    """The body of the record at ``offset``, checked to be ``opcode`` and to lie inside the file."""
    if offset < len(MAGIC) or offset + 9 > size:
        raise LogFormatError(f"{path}: {what} at offset {offset} lies outside the file")
    f.seek(offset)
    # With the length known from an index, header and body come in one read (one range request
    # on object storage); it is checked against the header all the same.
    whole = f.read(length) if length is not None and 9 <= length <= size - offset else None
    head = whole[:9] if whole is not None else f.read(9)
    body_len = struct.unpack_from("<Q", head, 1)[0]
    if head[0] != opcode or offset + 9 + body_len > size or (length is not None and 9 + body_len != length):
        raise LogFormatError(f"{path}: {what} at offset {offset} is damaged (wrong record type or length)")
    return memoryview(whole)[9:] if whole is not None else f.read(body_len)  # the body, not copied


def read_chunk(f: BinaryIO, idx: ChunkIndex, size: int, path: Path, *,
               views: bool = False) -> list[Schema | Channel | Message]:
    """Decompress and CRC-check one chunk; its records in file order. ``views``: message data are
    read-only memoryviews into the (verified) decompressed chunk instead of copies."""
    where = (f"{path}: chunk at offset {idx.chunk_start_offset} "
             f"(log time {idx.message_start_time}..{idx.message_end_time} ns)")
    body = _read_record(f, idx.chunk_start_offset, OP_CHUNK, idx.chunk_length, size, path, "a chunk")
    chunk = parse_chunk(body, where)
    if (chunk.message_start_time, chunk.message_end_time, chunk.uncompressed_size, chunk.compression,
            len(chunk.data)) != (idx.message_start_time, idx.message_end_time, idx.uncompressed_size,
                                 idx.compression, idx.compressed_size):
        raise LogFormatError(f"{where}: its header disagrees with the chunk index; the chunk is damaged")
    return chunk_records(chunk, where, views=views)


# Chunk record header: message_start_time, message_end_time, uncompressed_size, uncompressed_crc.
_CHUNK_HEAD = struct.Struct("<QQQI")


def parse_chunk(body: bytes, where: str) -> Chunk:
    """The chunk record's fields, with its CRC and size fields checked for plausibility. ``data``
    is a view into ``body`` (the compressed records are not copied)."""
    try:
        start, end, usize, crc = _CHUNK_HEAD.unpack_from(body, 0)
        stream = _Stream(body)
        stream.skip(_CHUNK_HEAD.size)
        compression = stream.read_prefixed_string()
        n = stream.read8()
        data = stream.view(n)
    except DAMAGE_ERRORS as exc:
        raise LogFormatError(f"{where} is damaged ({type(exc).__name__})") from None
    chunk = Chunk(compression=compression, data=data, message_start_time=start, message_end_time=end,  # type: ignore[arg-type]
                  uncompressed_crc=crc, uncompressed_size=usize)
    if chunk.uncompressed_crc == 0:
        raise LogFormatError(f"{where} has no CRC; GHOST episodes are written with one (damaged chunk header?)")
    if chunk.uncompressed_size > MAX_CHUNK_BYTES:
        raise LogFormatError(f"{where} claims {chunk.uncompressed_size} bytes uncompressed; it is damaged")
    return chunk


def chunk_records(chunk: Chunk, where: str, *, views: bool = False) -> list[Schema | Channel | Message]:
    """Decompress, CRC-check and parse a chunk (``views``: message data as memoryviews, see
    :func:`read_chunk`)."""
    data = _decompress(chunk, where)
    if zlib.crc32(data) != chunk.uncompressed_crc:
        raise LogFormatError(f"{where}: CRC mismatch, its content is damaged")
    try:
        return _chunk_records(data, views)
    except DAMAGE_ERRORS as exc:  # CRC matched but records do not parse: written wrongly, not damaged
        raise LogFormatError(f"{where}: its records do not parse ({type(exc).__name__}: {exc})") from None


_CHUNK_RECORD_TYPES = {0x03: Schema, 0x04: Channel}
OP_MESSAGE = 0x05
_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time


def _chunk_records(data: bytes, views: bool) -> list[Schema | Channel | Message]:
    """The records of a decompressed chunk. Message headers are unpacked in place and their data
    sliced once (a view, or one copy); every length is bounded by the chunk (EOFError past it)."""
    out: list[Schema | Channel | Message] = []
    view = memoryview(data)
    end, pos = len(data), 0
    while pos < end:
        if pos + _RECORD_HEAD.size > end:
            raise EOFError("a record header runs past the chunk")
        opcode, length = _RECORD_HEAD.unpack_from(data, pos)
        body, pos = pos + _RECORD_HEAD.size, pos + _RECORD_HEAD.size + length
        if pos > end:
            raise EOFError(f"record field of {length} bytes runs past the record")
        if opcode == OP_MESSAGE:
            if length < _MESSAGE_HEAD.size:
                raise EOFError(f"a message record of {length} bytes is shorter than its header")
            channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, body)
            payload = view[body + _MESSAGE_HEAD.size : pos]
            out.append(Message(channel_id=channel_id, log_time=log_time, publish_time=publish_time, sequence=sequence,
                               data=payload if views else bytes(payload)))  # type: ignore[arg-type]
        elif (kind := _CHUNK_RECORD_TYPES.get(opcode)) is not None:
            out.append(kind.read(_Stream(view[body:pos])))
    return out


def _decompress(chunk: Chunk, where: str) -> bytes:
    if chunk.compression == "":
        data = chunk.data
    elif chunk.compression == "zstd" and zstandard is not None:
        try:
            data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        except DAMAGE_ERRORS as exc:
            raise LogFormatError(f"{where} does not decompress ({type(exc).__name__}); it is damaged") from None
    else:
        raise LogFormatError(f"{where} uses compression {chunk.compression!r}; GHOST episodes use zstd")
    if len(data) != chunk.uncompressed_size:
        raise LogFormatError(f"{where} decompresses to {len(data)} bytes, not {chunk.uncompressed_size}; it is damaged")
    return data


class _Stream:
    """The minimal ReadDataStream mcap's record readers need, over bytes already read and bounded."""

    def __init__(self, data: bytes | memoryview) -> None:
        self._view = memoryview(data)
        self._pos = 0

    def view(self, n: int) -> memoryview:
        """The next ``n`` bytes, not copied."""
        if n < 0 or self._pos + n > len(self._view):
            raise EOFError(f"record field of {n} bytes runs past the record")
        out = self._view[self._pos : self._pos + n]
        self._pos += n
        return out

    def read(self, n: int) -> bytes:
        return bytes(self.view(n))

    def skip(self, n: int) -> None:
        self.view(n)

    @property
    def count(self) -> int:
        return self._pos

    def read1(self) -> int:
        return self.read(1)[0]

    def read2(self) -> int:
        return struct.unpack("<H", self.read(2))[0]

    def read4(self) -> int:
        return struct.unpack("<I", self.read(4))[0]

    def read8(self) -> int:
        return struct.unpack("<Q", self.read(8))[0]

    def read_prefixed_string(self) -> str:
        return self.read(self.read4()).decode("utf-8")


class _LRU:
    """Records by chunk offset, least recently used out past ``budget`` decompressed bytes."""

    def __init__(self, budget: int) -> None:
        self.budget = budget
        self.items: OrderedDict[int, tuple[int, TimedRecords]] = OrderedDict()
        self.bytes = 0

    def get(self, key: int) -> TimedRecords | None:
        hit = self.items.get(key)
        if hit is None:
            return None
        self.items.move_to_end(key)
        return hit[1]

    def put(self, key: int, size: int, recs: TimedRecords) -> None:
        if size > self.budget:
            return
        self.items[key] = (size, recs)
        self.bytes += size
        while self.bytes > self.budget:
            _, (old, _) = self.items.popitem(last=False)
            self.bytes -= old


class ChunkCache:
    """The verified records of the chunks a reader read last: a chunk read again (the small chunk
    every step of its span needs, an image chunk two neighbouring steps share) is not read,
    decompressed or CRC-checked again. Small chunks (up to ``small`` bytes decompressed) have their
    own pool, so image chunks passing through never push them out. The summary the cache is keyed
    by is CRC-checked and fixed for the reader's life."""

    def __init__(self, budget: int = 8 << 20, small: int = 256 << 10, small_budget: int = 2 << 20) -> None:
        self.small = small
        self._pools: tuple[_LRU, _LRU] = (_LRU(small_budget), _LRU(budget))

    def records(self, f: BinaryIO, idx: ChunkIndex, size: int, path: Path) -> TimedRecords:
        pool = self._pools[idx.uncompressed_size > self.small]
        recs = pool.get(idx.chunk_start_offset)
        if recs is None:
            recs = TimedRecords(read_chunk(f, idx, size, path, views=True))
            pool.put(idx.chunk_start_offset, idx.uncompressed_size, recs)
        return recs


class TimedRecords:
    """A chunk's records with its messages ordered by log time, so that a time range is found by
    bisection (``step(k)`` asks one small chunk for one step's messages out of many)."""

    def __init__(self, records: list[Schema | Channel | Message]) -> None:
        self.records = records
        # message positions by (log time, position): the order the merge yields them in
        self.order = sorted((i for i, r in enumerate(records) if isinstance(r, Message)),
                            key=lambda i: records[i].log_time)  # type: ignore[union-attr]
        self.times = [records[i].log_time for i in self.order]  # type: ignore[union-attr]

    def between(self, start_ns: int | None, end_ns: int | None) -> list[int]:
        """Positions of the messages with ``start_ns <= log_time < end_ns``, in log-time order."""
        lo = 0 if start_ns is None else bisect.bisect_left(self.times, start_ns)
        hi = len(self.times) if end_ns is None else bisect.bisect_left(self.times, end_ns)
        return self.order[lo:hi]


def iter_messages(
    f: BinaryIO, summary: Summary, size: int, path: Path, channel_ids: set[int] | None,
    start_ns: int | None, end_ns: int | None, cache: ChunkCache | None = None,
) -> Iterator[tuple[Channel, Message]]:
    """Messages of ``channel_ids`` (all when None) in ``[start_ns, end_ns)``, in log-time order,
    reading only the chunks whose time range and channels can hold them (through ``cache`` when
    given). Message data are read-only views into the verified chunk."""
    heap: list[tuple[int, int, int, object]] = []
    for idx in summary.chunk_indexes:
        if start_ns is not None and idx.message_end_time < start_ns:
            continue
        if end_ns is not None and idx.message_start_time >= end_ns:
            continue
        if channel_ids is not None and idx.message_index_offsets and not channel_ids & idx.message_index_offsets.keys():
            continue
        heap.append((idx.message_start_time, idx.chunk_start_offset, -1, idx))
    heapq.heapify(heap)
    while heap:
        _, offset, _, item = heapq.heappop(heap)
        if isinstance(item, ChunkIndex):
            timed = cache.records(f, item, size, path) if cache is not None \
                else TimedRecords(read_chunk(f, item, size, path, views=True))
            recs = timed.records
            for i in timed.between(start_ns, end_ns):
                rec = recs[i]
                if channel_ids is not None and rec.channel_id not in channel_ids:
                    continue
                channel = summary.channels.get(rec.channel_id)
                if channel is None:
                    raise LogFormatError(f"{path}: a message on channel {rec.channel_id}, which the summary does not list")
                heapq.heappush(heap, (rec.log_time, offset, i, (channel, rec)))
        else:
            yield item  # type: ignore[misc]


def unindexed_chunks(f: BinaryIO, summary: Summary, footer: Footer, path: Path) -> list[int]:
    """Offsets of chunk records in the data section that the summary's chunk index does not list.

    Walks the record headers (opcode, length) from the magic to the data-end record, seeking over
    every body: a few bytes read per record, no chunk decompressed. A record that runs past the
    data section is refused. Readers find messages through the chunk index, so an unlisted chunk
    holds data no reader sees (or a copy that contradicts a listed one): the file is invalid.
    """
    listed = {idx.chunk_start_offset for idx in summary.chunk_indexes}
    end = footer.summary_start - DATA_END_RECORD_SIZE
    pos, out = len(MAGIC), []
    while pos < end:
        f.seek(pos)
        head = f.read(9)
        if len(head) < 9:
            break
        opcode, length = head[0], struct.unpack_from("<Q", head, 1)[0]
        if pos + 9 + length > end:
            raise LogFormatError(f"{path}: the record at offset {pos} runs past the data section; the file is damaged")
        if opcode == OP_CHUNK and pos not in listed:
            out.append(pos)
        pos += 9 + length
    return out


def read_attachments(f: BinaryIO, summary: Summary, size: int, path: Path) -> Iterator[Attachment]:
    """Every attachment, its CRC checked (mcap's reader skips it)."""
    for ai in summary.attachment_indexes:
        body = _read_record(f, ai.offset, OP_ATTACHMENT, ai.length, size, path, f"attachment {ai.name!r}")
        try:
            att = Attachment.read(_Stream(body))
            crc = struct.unpack_from("<I", body, len(body) - 4)[0]
        except DAMAGE_ERRORS as exc:
            raise LogFormatError(f"{path}: attachment {ai.name!r} is damaged ({type(exc).__name__})") from None
        if crc == 0 or zlib.crc32(body[:-4]) != crc:
            raise LogFormatError(f"{path}: attachment {ai.name!r}: CRC mismatch, it is damaged")
        yield att


def read_metadata(f: BinaryIO, summary: Summary, size: int, path: Path) -> Iterator[Metadata]:
    """Every metadata record (MCAP gives them no CRC: the episode record carries its own)."""
    for mi in summary.metadata_indexes:
        body = _read_record(f, mi.offset, OP_METADATA, mi.length, size, path, f"metadata {mi.name!r}")
        try:
            yield Metadata.read(_Stream(body))
        except DAMAGE_ERRORS as exc:
            raise LogFormatError(f"{path}: metadata record {mi.name!r} is damaged ({type(exc).__name__})") from None


HASH_BLOCK = 1 << 20
NO_DATA_CRC = "the data section has no CRC"


def tolerated(problem: str | None, format_version: str) -> bool:
    """Whether a :func:`file_digest` problem is expected of a file of ``format_version``: format 1.0
    was written without a data-section CRC (its chunks carry theirs, and are checked)."""
    from ghost_logs.log.records import UNSEALED_FORMAT_VERSIONS

    return problem is not None and NO_DATA_CRC in problem and format_version in UNSEALED_FORMAT_VERSIONS


def file_digest(path: Path | str) -> tuple[str, str | None]:
    """``(sha256 of the file, problem)``, streamed in one pass: the problem is None when the
    data-section CRC (every byte before the summary) matches, else what is wrong. ``path`` may be
    a remote URL (:mod:`ghost_logs.storage`; read in full)."""
    from ghost_logs import storage

    h = hashlib.sha256()
    with storage.open_read(storage.location(path)) as f:
        size = f.seek(0, io.SEEK_END)
        try:
            footer = read_footer(f, size, path)
        except LogFormatError as exc:
            problem: str | None = str(exc)
            data_end = None
        else:
            problem, data_end = None, footer.summary_start - DATA_END_RECORD_SIZE
        f.seek(0)
        crc, pos = 0, 0
        while block := f.read(HASH_BLOCK):
            h.update(block)
            if data_end is not None and pos < data_end:
                crc = zlib.crc32(block[: data_end - pos], crc)
            pos += len(block)
        if data_end is not None:
            f.seek(data_end)
            rec = f.read(DATA_END_RECORD_SIZE)
            if len(rec) < DATA_END_RECORD_SIZE or rec[0] != OP_DATA_END or struct.unpack_from("<Q", rec, 1)[0] != 4:
                problem = f"{path}: no data-end record before the summary; the file is damaged"
            elif (want := struct.unpack_from("<I", rec, 9)[0]) == 0:
                problem = f"{path}: {NO_DATA_CRC}; GHOST episodes are written with one"
            elif want != crc:
                problem = f"{path}: data-section CRC mismatch: some bytes of the file are damaged"
    return h.hexdigest(), problem


class CountingReader:
    """A read-only file wrapper that counts the bytes read, to show what random access costs.

    Deliberately not an ``io.RawIOBase``: mcap wraps raw streams in buffered readers that close
    the stream when they are collected.
    """

    def __init__(self, raw: io.BufferedReader | io.RawIOBase) -> None:
        self._raw = raw
        self.bytes_read = 0

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        return self._raw.seek(offset, whence)

    def tell(self) -> int:
        return self._raw.tell()

    def read(self, size: int = -1) -> bytes:
        data = self._raw.read(size)
        self.bytes_read += len(data)
        return data

    def readinto(self, b: bytearray | memoryview) -> int:  # type: ignore[override]
        n = self._raw.readinto(b)
        self.bytes_read += n or 0
        return n or 0

    def close(self) -> None:
        self._raw.close()

    def fileno(self) -> int:
        return self._raw.fileno()
