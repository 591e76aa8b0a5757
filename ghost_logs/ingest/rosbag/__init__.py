"""``ghost ingest rosbag``: ROS 1 ``.bag`` files and ROS 2 bag folders -> platform episodes.

Two passes over the bag (:mod:`.scan`, then :mod:`.write`). The first reads every mapped topic's
timestamps, decodes all small messages (tf, camera_info, joints, poses, gripper, action, markers)
and the first image of each camera, and checks the whole input; :mod:`.plan` then cuts episodes
and puts every stream on the step clock. Only then does the second pass stream the selected
images into the writer, one episode at a time.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ghost_logs.errors import IngestError
from ghost_logs.ingest.common import OutputBatch, safe_name
from ghost_logs.ingest.mapping import RosbagMapping, load_mapping
from ghost_logs.ingest.rosbag.bag import open_reader
from ghost_logs.ingest.rosbag.plan import plan, segments
from ghost_logs.ingest.rosbag.scan import scan
from ghost_logs.ingest.rosbag.write import write_episode

__all__ = ["bag_topics", "ingest_rosbag"]


def bag_topics(bag: str | Path) -> list[tuple[str, str, int]]:
    """``[(topic, type, message count), ...]`` of a bag, to write its mapping from."""
    reader = open_reader([Path(bag)])
    try:
        return [(t, str(i.msgtype), int(i.msgcount)) for t, i in sorted(reader.topics.items())]
    finally:
        reader.close()


def ingest_rosbag(
    bag: str | Path | Sequence[str | Path],
    mapping: str | Path | RosbagMapping,
    workspace: str | Path,
    *,
    task: str | None = None,
    name: str | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> list[Path]:
    """Import one ROS 1 ``.bag`` or ROS 2 bag folder into ``<workspace>/episodes/<name>.mcap``.

    ``bag`` may also be the parts of a split ROS 1 recording (``rosbag record --split``), read as
    one. ``name`` (else the mapping's ``name``, else the bag's) names the episode, or prefixes
    ``<name>_000``, ``<name>_001``, … when the bag is cut into several; an existing file of that
    name is refused unless ``overwrite``.

    Returns the written episode paths. Raises :class:`IngestError` — with nothing written — when
    the mapping names a topic the bag lacks, a camera has no calibration, an episode has no data,
    or anything else in the input is unusable.
    """
    parts = [Path(bag)] if isinstance(bag, str | Path) else [Path(b) for b in bag]
    if not parts:
        raise IngestError("no bag given")
    first = parts[0]
    m = mapping if isinstance(mapping, RosbagMapping) else load_mapping(mapping, task=task)
    if task:
        m.task = task
    prefix = safe_name(name or m.name or (first.stem if first.suffix == ".bag" else first.name))
    reader = open_reader(parts)
    try:
        sc = scan(reader, m, parts)
        plans = [plan(sc, m, s) for s in segments(sc, m, prefix)]
        batch = OutputBatch.for_workspace(workspace, overwrite=overwrite)
        batch.check_free([p.seg.name for p in plans])
        with batch:
            for p in plans:
                write_episode(reader, sc, m, p, batch.reserve(p.seg.name), progress)
    finally:
        reader.close()
    return list(batch.written)
