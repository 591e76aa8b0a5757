"""Content digest of an episode that ignores wall-clock fields: two recordings of the same seed
must have the same digest (determinism), whatever day they were recorded."""

from __future__ import annotations

import hashlib
from pathlib import Path

from mcap.reader import make_reader

from ghost_logs.log.records import EPISODE_METADATA, EPISODE_START_METADATA

# Record fields that say *when* or *which copy*, not *what*.
WALL_CLOCK_FIELDS = ("recorded_at", "episode_id", "software_version", "record_crc32")


def episode_digest(path: str | Path, ignore: tuple[str, ...] = WALL_CLOCK_FIELDS) -> str:
    """sha256 over every message (topic, log time, bytes), attachment and metadata, minus ``ignore`` keys."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _, channel, msg in reader.iter_messages(log_time_order=False):
            h.update(channel.topic.encode())
            h.update(msg.log_time.to_bytes(8, "little", signed=True))
            h.update(msg.data)
        for att in reader.iter_attachments():
            h.update(att.name.encode())
            h.update(att.data)
        for md in reader.iter_metadata():
            items = md.metadata.items()
            if md.name in (EPISODE_METADATA, EPISODE_START_METADATA):
                items = [(k, v) for k, v in items if k not in ignore]
            h.update(md.name.encode())
            h.update(repr(sorted(items)).encode())
    return h.hexdigest()
