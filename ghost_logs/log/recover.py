"""``ghost logs recover``: rebuild a valid episode from a file whose writer died mid-episode.

Every complete chunk is kept. Steps are complete when their keypoints message (written last in a
step) survived; anything logged after the last complete step is dropped. The result carries a
``ghost.episode`` record with ``status = incomplete``.
"""

from __future__ import annotations

import os
import struct
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from ghost_logs.errors import LogFormatError
from ghost_logs.log import messages as m
from ghost_logs.log.reader import EpisodeReader
from ghost_logs.log.records import EPISODE_METADATA, EPISODE_START_METADATA, STEP_TIMES_ATTACHMENT
from ghost_logs.log.writer import PROFILE

STATIC_TOPICS = (m.TOPIC_TF_STATIC, m.TOPIC_LANGUAGE)


def _salvage(path: Path) -> tuple[dict[int, Schema], dict[int, Channel], list[Message], dict[str, dict[str, str]]]:
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    msgs: list[Message] = []
    metas: dict[str, dict[str, str]] = {}
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False, record_size_limit=1 << 31).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    msgs.append(rec)
                elif isinstance(rec, Metadata):
                    metas[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Attachment):
                    pass
        except (McapError, ValueError, EOFError, AssertionError, IndexError, KeyError, struct.error):
            pass  # the torn end of the file: everything before it is kept
    return schemas, channels, msgs, metas


def recover(in_path: str | Path, out_path: str | Path, *, overwrite: bool = False) -> int:
    """Recover ``in_path`` into ``out_path``; returns the number of steps recovered."""
    src, dst = Path(in_path), Path(out_path)
    if not src.is_file():
        raise LogFormatError(f"{src}: no such file")
    if dst.exists() and not overwrite:
        raise LogFormatError(f"{dst}: already exists; choose another output path")
    with open(src, "rb") as f:
        if f.read(5) != b"\x89MCAP":
            raise LogFormatError(f"{src}: not an MCAP file (bad magic bytes); nothing to recover")
    try:
        EpisodeReader(src).close()
    except LogFormatError:
        pass
    else:
        raise LogFormatError(f"{src}: already a complete, readable episode; nothing to recover")
    schemas, channels, msgs, metas = _salvage(src)
    start = metas.get(EPISODE_START_METADATA)
    if start is None:
        raise LogFormatError(f"{src}: no '{EPISODE_START_METADATA}' record survived; not a GHOST episode")
    kp_ids = {cid for cid, ch in channels.items() if ch.topic == m.TOPIC_KEYPOINTS}
    step_times = sorted({msg.log_time for msg in msgs if msg.channel_id in kp_ids})
    if step_times:
        last = step_times[-1]
        keep = [msg for msg in msgs if msg.log_time <= last and msg.channel_id in channels]
    else:  # no complete step: only what was written at open (calibration, instruction) survives
        last = int(start["start_time_ns"])
        static = {cid for cid, ch in channels.items() if ch.topic in STATIC_TOPICS or ch.topic.endswith("/camera_info")}
        keep = [msg for msg in msgs if msg.channel_id in static]

    record = dict(start)
    record.update(status="incomplete", num_steps=str(len(step_times)), end_time_ns=str(last),
                  failure_reason=record.get("failure_reason") or "recording ended without close; recovered")
    dst.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dst.name}.", suffix=".part", dir=dst.parent)  # same file system
    try:
        with os.fdopen(fd, "wb") as out:
            w = McapWriter(out, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
            w.start(profile=PROFILE, library="ghost-platform recover")
            schema_ids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in schemas.items()}
            chan_ids = {
                cid: w.register_channel(ch.topic, ch.message_encoding, schema_ids.get(ch.schema_id, 0), ch.metadata)
                for cid, ch in channels.items()
            }
            for msg in keep:
                w.add_message(chan_ids[msg.channel_id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
            w.add_attachment(time.time_ns(), int(start["start_time_ns"]), STEP_TIMES_ATTACHMENT,
                             "application/octet-stream", np.asarray(step_times, dtype="<i8").tobytes())
            w.add_metadata(EPISODE_METADATA, record)
            w.finish()
        os.replace(tmp, dst)
    finally:
        Path(tmp).unlink(missing_ok=True)
    return len(step_times)
