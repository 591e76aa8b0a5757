"""``EpisodeReader``: open a GHOST episode, read its record and calibration, and any step at random.

Random access uses the MCAP chunk index: ``step(k)`` reads the chunks whose time range holds
step k's log time, nothing else. Every way a file can be broken becomes a one-line
:class:`LogFormatError` that names the file and says what to do.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

import numpy as np
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from ghost_logs import storage
from ghost_logs.errors import GhostError, LogFormatError
from ghost_logs.log import integrity
from ghost_logs.log import messages as m
from ghost_logs.log.decode import (
    action_of,
    decode_color,
    decode_depth,
    fill_step,
    goal_from_msg,
    keypoints_of,
    outcome_from_msg,
    points_array,
    subgoal_from_msg,
    transform_to_matrix,
)
from ghost_logs.log.integrity import DAMAGE_ERRORS, CountingReader
from ghost_logs.log.malloc import keep_freed_memory
from ghost_logs.log.records import (
    EPISODE_METADATA,
    EPISODE_START_METADATA,
    MOUNT_FRAMES,
    STEP_TIMES_ATTACHMENT,
    CameraSpec,
    EpisodeRecord,
    GoalPrediction,
    Step,
    StepOutcome,
    SubGoal,
    decode_record,
)

__all__ = ["EpisodeReader", "UnclosedEpisodeError", "decode_color", "decode_depth", "points_array",
           "transform_to_matrix"]

SMALL_TOPICS = (m.TOPIC_KEYPOINTS, m.TOPIC_ACTION, m.TOPIC_ACTION_EXPERT, m.TOPIC_INTERVENTION, m.TOPIC_JOINTS,
                m.TOPIC_TF)
# Per-step topics that only some episodes carry (recovery demonstrations), read through messages().
OPTIONAL_PER_STEP_TOPICS = (m.TOPIC_RECOVERY,)


def is_per_step(topic: str) -> bool:
    """Topics the format allows at most one message of per step, at the step's log time (keypoints:
    exactly one); docs/log-format.md, Time."""
    return topic in SMALL_TOPICS or topic in OPTIONAL_PER_STEP_TOPICS or (topic.startswith("/cameras/") and topic.endswith("/image"))


class UnclosedEpisodeError(LogFormatError):
    """A GHOST episode whose writer never closed it; ``record`` is what the writer knew at open."""

    def __init__(self, message: str, record: EpisodeRecord) -> None:
        super().__init__(message)
        self.record = record


@dataclass
class SmallTopics:
    """Everything of an episode except images, from one pass over its small chunks."""

    trajectory: dict[str, np.ndarray | None]
    subgoals: list[SubGoal] = field(default_factory=list)
    outcomes: list[StepOutcome] = field(default_factory=list)
    goal_predictions: list[GoalPrediction] = field(default_factory=list)
    language: list[tuple[int, str]] = field(default_factory=list)


@dataclass(frozen=True)
class TopicInfo:
    topic: str
    type: str
    count: int


class EpisodeReader:
    """Read a GHOST episode file, local or remote (an fsspec URL such as ``s3://bucket/ep.mcap``,
    read by range requests: :mod:`ghost_logs.storage`). Use as a context manager (or call :meth:`close`)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        keep_freed_memory()  # a step's buffers are not faulted in afresh every step (ghost_logs.log.malloc)
        self.path: Path | str = storage.location(path)
        try:
            raw = storage.open_read(self.path)
        except FileNotFoundError:
            raise LogFormatError(f"{self.path}: no such file") from None
        except IsADirectoryError:
            raise LogFormatError(f"{self.path}: is a directory, not an .mcap episode file") from None
        except OSError as exc:
            raise LogFormatError(f"{self.path}: cannot be opened ({exc.strerror or exc})") from None
        self._remote = raw if isinstance(raw, storage.RangeReader) else None
        self._stream = CountingReader(raw)
        self._small: SmallTopics | None = None
        self._chunks = integrity.ChunkCache()
        try:
            self._open()
        except LogFormatError:
            self.close()
            raise
        except (*DAMAGE_ERRORS, OSError) as exc:
            self.close()
            raise LogFormatError(f"{self.path}: not a readable MCAP file ({type(exc).__name__}: {exc})") from None

    # ------------------------------------------------------------------ opening
    def _open(self) -> None:
        self._size = size = self._remote.size if self._remote else os.fstat(self._stream.fileno()).st_size
        if size == 0:
            raise LogFormatError(f"{self.path}: the file is empty (0 bytes)")
        if self._stream.read(8) != integrity.MAGIC:
            raise LogFormatError(f"{self.path}: not an MCAP file (bad magic bytes)")
        try:
            footer = integrity.read_footer(self._stream, size, self.path)
        except LogFormatError as exc:
            start = self._start_record()
            if start is not None:
                raise UnclosedEpisodeError(
                    f"{self.path}: the recording was never closed (its writer was killed, or is still writing); "
                    f"recover the complete chunks with `ghost logs recover {self.path} OUT.mcap`", start
                ) from None
            raise LogFormatError(
                f"{exc}; it is truncated or its writer was killed. Recover the complete chunks with "
                f"`ghost logs recover {self.path} OUT.mcap`"
            ) from None
        integrity.verify_summary_crc(self._stream, footer, self.path)
        self._footer = footer
        self._stream.seek(0)
        self._reader = SeekingReader(self._stream, record_size_limit=size)
        summary = self._reader.get_summary()
        if summary is None or summary.statistics is None:
            raise LogFormatError(f"{self.path}: the MCAP file has no summary section; rewrite it with indexes")
        self._summary = summary
        # The walk over every record header costs a request per chunk remotely; there it is part
        # of the full check (`verify`) instead.
        if not self._remote:
            self._refuse_unlisted_chunks()
        self._read_record()
        self._channels: dict[int, Channel] = dict(summary.channels)
        self._schemas: dict[int, Schema] = dict(summary.schemas)
        self._topic_ids: dict[str, int] = {ch.topic: cid for cid, ch in self._channels.items()}
        counts = summary.statistics.channel_message_counts
        self.topics: dict[str, TopicInfo] = {
            ch.topic: TopicInfo(ch.topic, self._schemas[ch.schema_id].name if ch.schema_id else "", counts.get(cid, 0))
            for cid, ch in sorted(self._channels.items())
        }
        self.cameras: dict[str, CameraSpec] = self._read_cameras()
        self._per_step = frozenset(t for t in self.topics if is_per_step(t))  # looked up per message

    def _refuse_unlisted_chunks(self) -> None:
        unlisted = integrity.unindexed_chunks(self._stream, self._summary, self._footer, self.path)
        if unlisted:
            raise LogFormatError(
                f"{self.path}: {len(unlisted)} chunk(s) of the data section (first at offset {unlisted[0]}) are not in "
                "the summary's chunk index, so readers would not see them; the file was damaged or rewritten wrongly"
            )

    def _read_record(self) -> None:
        metas = {md.name: md.metadata for md in integrity.read_metadata(self._stream, self._summary, self._size, self.path)}
        if EPISODE_METADATA not in metas:
            if EPISODE_START_METADATA in metas:
                raise LogFormatError(f"{self.path}: the episode was never closed; run `ghost logs recover`")
            raise LogFormatError(
                f"{self.path}: an MCAP file but not a GHOST episode (no '{EPISODE_METADATA}' metadata record); "
                "import foreign recordings with `ghost ingest rosbag`"
            )
        try:
            self.record: EpisodeRecord = decode_record(metas[EPISODE_METADATA])
        except DAMAGE_ERRORS as exc:
            raise LogFormatError(f"{self.path}: the '{EPISODE_METADATA}' record is malformed ({exc})") from None
        times = None
        for att in integrity.read_attachments(self._stream, self._summary, self._size, self.path):
            if att.name == STEP_TIMES_ATTACHMENT:
                if len(att.data) % 8:
                    raise LogFormatError(f"{self.path}: the step clock holds {len(att.data)} bytes, not whole int64s")
                times = np.frombuffer(att.data, dtype="<i8").astype(np.int64)
        if times is None:
            raise LogFormatError(f"{self.path}: the '{STEP_TIMES_ATTACHMENT}' attachment (step clock) is missing")
        self.step_times_ns: np.ndarray = times

    def _start_record(self) -> EpisodeRecord | None:
        """The ``ghost.episode_start`` record at the head of an unclosed file (written before any chunk)."""
        self._stream.seek(0)
        try:
            records = StreamReader(self._stream, skip_magic=False, record_size_limit=max(self._size, 1)).records
            for i, rec in enumerate(records):
                if isinstance(rec, Metadata) and rec.name == EPISODE_START_METADATA:
                    return decode_record(dict(rec.metadata))
                if i > 8 or isinstance(rec, Chunk):
                    return None
        except DAMAGE_ERRORS:
            return None
        return None

    def _decode(self, schema: Schema | None, channel: Channel, message: Message) -> object:
        if schema is None or schema.encoding != "ros2msg" or channel.message_encoding != "cdr":
            raise LogFormatError(f"{self.path}: topic {channel.topic} is not ROS 2 CDR")
        try:
            return m.deserialize(message.data, schema.name)
        except Exception as exc:  # rosbags raises many types for bad bytes
            raise LogFormatError(f"{self.path}: a {schema.name} message on {channel.topic} does not decode ({exc})") from None

    def _messages(
        self, topics: list[str] | None = None, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[tuple[str, int, object]]:
        """(topic, log_time_ns, decoded message) in log-time order; end is exclusive. Every chunk
        read is CRC-checked; damage is a LogFormatError naming the chunk and its time range."""
        ids = None if topics is None else {self._topic_ids[t] for t in topics if t in self._topic_ids}
        if ids is not None and not ids:
            return
        try:
            for channel, message in integrity.iter_messages(self._stream, self._summary, self._size, self.path,
                                                            ids, start_ns, end_ns, self._chunks):
                schema = self._schemas.get(channel.schema_id) if channel.schema_id else None
                yield channel.topic, message.log_time, self._decode(schema, channel, message)
        except DAMAGE_ERRORS as exc:
            raise LogFormatError(f"{self.path}: a chunk could not be read ({type(exc).__name__}: {exc})") from None

    def verify(self, *, chunks: bool = True) -> None:
        """Check every byte: the data-section CRC over the whole file (streamed), then (``chunks``)
        every chunk's own CRC, one chunk in memory at a time."""
        _, problem = integrity.file_digest(self.path)
        if problem and not integrity.tolerated(problem, self.record.format_version):
            raise LogFormatError(problem)
        if self._remote:
            self._refuse_unlisted_chunks()
        for idx in self._summary.chunk_indexes if chunks else ():
            integrity.read_chunk(self._stream, idx, self._size, self.path)

    def _read_cameras(self) -> dict[str, CameraSpec]:
        info_topics = [t for t in self.topics if t.startswith("/cameras/") and t.endswith("/camera_info")]
        mounts: dict[str, tuple[str, np.ndarray]] = {}  # optical frame -> (parent frame, T_parent_optical)
        infos: dict[str, object] = {}
        for topic, _, msg in self._messages([*info_topics, m.TOPIC_TF_STATIC]):
            if topic == m.TOPIC_TF_STATIC:
                for tf in msg.transforms:
                    mounts[tf.child_frame_id] = (tf.header.frame_id, transform_to_matrix(tf))
            else:
                infos.setdefault(topic.split("/")[2], msg)
        cams = {}
        for name, info in infos.items():
            mount = mounts.get(m.optical_frame(name))
            if mount is None or mount[0] not in MOUNT_FRAMES:
                continue  # reported by `ghost logs check`; a camera without extrinsics is not usable
            parent, T = mount
            try:
                cams[name] = CameraSpec(
                    name=name, K=np.asarray(info.k, dtype=np.float64).reshape(3, 3), width=int(info.width),
                    height=int(info.height), D=np.asarray(info.d, dtype=np.float64),
                    has_depth=m.depth_topic(name) in self.topics, parent_frame=parent,
                    T_world_optical=T if parent == "world" else None, T_parent_optical=T,
                )
            except (GhostError, ValueError, TypeError) as exc:  # CameraSpec validates as for a writer
                raise LogFormatError(f"{self.path}: the calibration of camera `{name}` is invalid ({exc})") from None
        return cams

    # ------------------------------------------------------------------ public API
    @property
    def num_steps(self) -> int:
        return len(self.step_times_ns)

    def uncalibrated_cameras(self) -> list[str]:
        """Cameras that carry images but have no usable calibration (camera_info and extrinsics):
        such a file is invalid. Sorted, each camera once."""
        with_images = {t.split("/")[2] for t in self.topics if t.startswith("/cameras/") and t.endswith("/image")}
        return sorted(with_images - set(self.cameras))

    @property
    def bytes_read(self) -> int:
        """Bytes read from the file so far (opening included)."""
        return self._stream.bytes_read

    @property
    def bytes_fetched(self) -> int:
        """Bytes that came from storage so far: over the network for a remote file (read-ahead
        included), else the bytes read."""
        return self._remote.bytes_fetched if self._remote else self._stream.bytes_read

    @property
    def requests(self) -> int:
        """Range requests made so far (remote files; 0 for local ones)."""
        return self._remote.requests if self._remote else 0

    @property
    def file_size(self) -> int:
        return self._size if self._remote else os.path.getsize(self.path)

    @property
    def instruction(self) -> str:
        return self.record.info.instruction

    def _fill(self, step: Step, topic: str, msg: object) -> None:
        try:
            fill_step(step, topic, msg)
        except LogFormatError as exc:
            raise LogFormatError(f"{self.path}: {topic} at {step.log_time_ns} ns: {exc}") from None
        except Exception as exc:  # a message that decoded but holds nonsense
            raise LogFormatError(f"{self.path}: {topic} at {step.log_time_ns} ns is malformed "
                                 f"({type(exc).__name__}: {exc})") from None

    def _check_step(self, k: int) -> int:
        if not -self.num_steps <= k < self.num_steps:
            raise LogFormatError(f"{self.path}: step {k} is out of range; the episode has {self.num_steps} steps")
        return k % self.num_steps

    def step(self, k: int) -> Step:
        """Step ``k`` with every topic aligned to it, images decoded; reads only the chunks around it."""
        k = self._check_step(k)
        t = int(self.step_times_ns[k])
        step = Step(index=k, log_time_ns=t)
        seen: set[str] = set()
        for topic, _, msg in self._messages(start_ns=t, end_ns=t + 1):
            self._note(seen, topic, k, t)
            self._fill(step, topic, msg)
        self._require_keypoints(seen, k, t)
        self._set_camera_poses(step)
        return step

    def _note(self, seen: set[str], topic: str, k: int, t: int) -> None:
        """Refuse a second message of a per-step topic on step ``k``."""
        if topic in self._per_step:
            if topic in seen:
                raise LogFormatError(f"{self.path}: step {k} has two {topic} messages at {t} ns; the format allows one "
                                     "per step (a duplicated chunk?)")
            seen.add(topic)

    def _require_keypoints(self, seen: set[str], k: int, t: int) -> None:
        if m.TOPIC_KEYPOINTS not in seen:
            raise LogFormatError(f"{self.path}: step {k} has no {m.TOPIC_KEYPOINTS} message at its time {t} ns; every "
                                 "step has exactly one")

    def _off_clock(self, topic: str, t: int) -> LogFormatError:
        return LogFormatError(f"{self.path}: a {topic} message at {t} ns is not on the step clock; every per-step "
                              "message has exactly its step's log time")

    def _set_camera_poses(self, step: Step) -> None:
        for name, cam in self.cameras.items():
            if cam.fixed:
                step.camera_poses[name] = cam.T_world_optical
            elif step.ee_pose is not None:
                step.camera_poses[name] = step.ee_pose @ cam.T_parent_optical

    def iter_steps(self, start: int = 0, stop: int | None = None, *, images: bool = True) -> Iterator[Step]:
        """Steps ``start`` .. ``stop - 1`` in one pass over the file; ``images=False`` skips the image chunks."""
        stop = self.num_steps if stop is None else min(stop, self.num_steps)
        if start >= stop:
            return
        index = {int(t): i for i, t in enumerate(self.step_times_ns[start:stop], start)}
        topics = None if images else [*SMALL_TOPICS, m.TOPIC_GOAL, m.TOPIC_EVENTS]
        current: Step | None = None
        seen: set[str] = set()
        for topic, t, msg in self._messages(topics, int(self.step_times_ns[start]), int(self.step_times_ns[stop - 1]) + 1):
            k = index.get(t)
            if k is None:
                if topic in self._per_step:
                    raise self._off_clock(topic, t)
                continue
            if current is None or current.index != k:
                if current is not None:
                    self._require_keypoints(seen, current.index, current.log_time_ns)
                    self._set_camera_poses(current)
                    yield current
                expected = start if current is None else current.index + 1
                if k != expected:
                    self._require_keypoints(set(), expected, int(self.step_times_ns[expected]))
                current, seen = Step(index=k, log_time_ns=t), set()
            self._note(seen, topic, k, t)
            self._fill(current, topic, msg)
        if current is None:
            self._require_keypoints(set(), start, int(self.step_times_ns[start]))
        else:
            self._require_keypoints(seen, current.index, current.log_time_ns)
            if current.index != stop - 1:
                self._require_keypoints(set(), current.index + 1, int(self.step_times_ns[current.index + 1]))
            self._set_camera_poses(current)
            yield current

    def small_topics(self) -> SmallTopics:
        """Trajectory, sub-goals, outcomes, goal predictions and language in one pass over the
        small chunks (no image is read); cached, so the methods below share it."""
        if self._small is not None:
            return self._small
        n = self.num_steps
        index = {int(t): i for i, t in enumerate(self.step_times_ns)}
        kp = np.full((n, 4, 3), np.nan)
        conf = np.zeros((n, 4))
        grip = np.full(n, np.nan)
        closed = np.zeros(n, dtype=bool)
        actions = {t: np.full((n, 10), np.nan) for t in m.ACTION_TOPICS if t in self.topics}
        seen_action = {t: np.zeros(n, dtype=bool) for t in actions}
        intervention = np.zeros(n, dtype=bool) if m.TOPIC_INTERVENTION in self.topics else None
        small = SmallTopics(trajectory={})
        topics = [m.TOPIC_KEYPOINTS, *m.ACTION_TOPICS, m.TOPIC_INTERVENTION, m.TOPIC_SUBGOALS, m.TOPIC_EVENTS,
                  m.TOPIC_GOAL, m.TOPIC_LANGUAGE]
        has_kp = np.zeros(n, dtype=bool)
        for topic, t, msg in self._messages(topics):
            try:
                if topic == m.TOPIC_SUBGOALS:
                    small.subgoals.append(subgoal_from_msg(msg, t))
                elif topic == m.TOPIC_EVENTS:
                    small.outcomes.append(outcome_from_msg(msg, t))
                elif topic == m.TOPIC_GOAL:
                    small.goal_predictions.append(goal_from_msg(msg, t))
                elif topic == m.TOPIC_LANGUAGE:
                    small.language.append((t, msg.data))
                elif (k := index.get(t)) is None:
                    raise self._off_clock(topic, t)
                elif topic == m.TOPIC_KEYPOINTS:
                    self._once(has_kp, k, topic, t)
                    kp[k], conf[k] = keypoints_of(msg)
                    grip[k] = msg.gripper_opening_m
                    closed[k] = msg.gripper_closed
                elif topic in actions:
                    self._once(seen_action[topic], k, topic, t)
                    actions[topic][k] = action_of(msg)
                elif intervention is not None and topic == m.TOPIC_INTERVENTION:
                    intervention[k] = bool(msg.data)
            except LogFormatError as exc:
                if str(exc).startswith(str(self.path)):
                    raise
                raise LogFormatError(f"{self.path}: {topic} at {t} ns: {exc}") from None
        if n and not has_kp.all():
            k = int(np.flatnonzero(~has_kp)[0])
            self._require_keypoints(set(), k, int(self.step_times_ns[k]))
        small.subgoals.sort(key=lambda sg: (sg.index, sg.step))
        small.trajectory = {"log_time_ns": self.step_times_ns.copy(), "keypoints": kp, "keypoint_confidence": conf,
                            "gripper_opening_m": grip, "gripper_closed": closed, "action": actions.get(m.TOPIC_ACTION),
                            "expert_action": actions.get(m.TOPIC_ACTION_EXPERT), "intervention": intervention}
        self._small = small
        return small

    def _once(self, seen: np.ndarray, k: int, topic: str, t: int) -> None:
        if seen[k]:
            self._note({topic}, topic, k, t)
        seen[k] = True

    def trajectory(self) -> dict[str, np.ndarray | None]:
        """Per-step arrays from the small topics only (no image is read).

        ``log_time_ns`` (N,), ``keypoints`` (N, 4, 3), ``keypoint_confidence`` (N, 4),
        ``gripper_opening_m`` (N,), ``gripper_closed`` (N,) bool, ``action`` (N, 10) or None,
        ``expert_action`` (N, 10) or None (``/action/expert``), ``intervention`` (N,) bool or None.
        A step without a message of an action topic holds NaN there.
        """
        return {k: None if v is None else v.copy() for k, v in self.small_topics().trajectory.items()}

    def actions(self, topic: str = m.TOPIC_ACTION) -> np.ndarray | None:
        """(N, 10) actions of one action topic (``/action``, ``/action/expert``), NaN on steps
        without one; None when the episode has no such topic."""
        if topic not in m.ACTION_TOPICS:
            raise LogFormatError(f"{topic!r} is not an action topic; use one of {', '.join(m.ACTION_TOPICS)}")
        key = "action" if topic == m.TOPIC_ACTION else "expert_action"
        a = self.small_topics().trajectory[key]
        return None if a is None else a.copy()

    def subgoals(self) -> list[SubGoal]:
        return list(self.small_topics().subgoals)

    def outcomes(self) -> list[StepOutcome]:
        return list(self.small_topics().outcomes)

    def goal_predictions(self) -> list[GoalPrediction]:
        return list(self.small_topics().goal_predictions)

    def language(self) -> list[tuple[int, str]]:
        """(log_time_ns, instruction) of every instruction given."""
        return list(self.small_topics().language)

    def messages(self, topics: list[str]) -> Iterator[tuple[str, int, object]]:
        """(topic, log_time_ns, decoded ROS message) of ``topics`` in log-time order, as written: for
        what the typed views above leave out (every re-published ``camera_info``, raw quaternions,
        joint velocities). Reads only the chunks that hold those topics."""
        return self._messages([t for t in topics if t in self.topics])

    def close(self) -> None:
        self._stream.close()

    def __enter__(self) -> EpisodeReader:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
