"""``EpisodeWriter``: one episode -> one ``.mcap`` file (ROS 2 CDR, zstd chunks, indexed, summarised).

File layout, chosen so that a crash loses little and a reader touches little:

* the first chunk holds only calibration (``camera_info``, ``/tf_static``) and the instruction;
* images go into *image chunks* cut by size (``chunk_size``);
* every other per-step topic is buffered and written as a *small chunk* every
  ``small_chunk_steps`` steps, right after the image chunk in progress is finished. A small chunk
  that is on disk therefore implies every image of its steps is on disk too, and analysis that
  needs no pixels (the catalog) decompresses the small chunks only;
* within a step the keypoints message is written last: it marks the step complete for ``recover``.

Lifecycle: the constructor only checks its arguments; :meth:`EpisodeWriter.open` (or entering the
``with`` block) creates the file; the writer ends with exactly one of ``finish(outcome, extra=...)``
(a ``complete`` episode), ``abort(failure)`` (an ``incomplete`` one) or ``discard()``. The info
given at construction is the writer's own copy: what only the end knows (the outcome, extra
record fields such as timings) is passed to ``finish``.

Validation happens before anything of the call is written, so a refused call leaves the file as
it was, and the writer can go on.

The file is written under a hidden temporary name beside the episode (``.<name>.<token>.partial``)
and renamed to the episode's name when the writer ends, so nothing under that name is ever a torn
file, and a killed recording never blocks a rerun. Nothing recorded is deleted by an error:
leaving the ``with`` block by an exception (a refused call, Ctrl-C, a bug in the caller) aborts,
which closes the file as a valid **incomplete** episode holding every step written so far, with
the failure in the record's ``failure_reason``; with no step written yet there is nothing to keep
and no file is left. Only :meth:`discard` removes a recording with steps. A step is committed with
SIGINT held off (main thread), so Ctrl-C never tears a step in half. A killed process, or a file
system that fails (disk full), leaves the temporary file unclosed for ``ghost logs recover``,
which keeps every complete chunk.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import glob
import io
import os
import secrets
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType

import numpy as np
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from ghost_logs import storage
from ghost_logs.errors import WriterError
from ghost_logs.log import messages as m
from ghost_logs.log.records import (
    EPISODE_METADATA,
    EPISODE_START_METADATA,
    STEP_TIMES_ATTACHMENT,
    CameraSpec,
    EpisodeInfo,
    EpisodeOutcome,
    GoalPrediction,
    JointState,
    StepOutcome,
    SubGoal,
    encode_record,
    keypoint_names_for,
)
from ghost_logs.log.ros import LATCHED_QOS, camera_info_msg, encode_color, header, points_msg, transform_msg
from ghost_logs.log.step_input import sigint_held, step_messages, validate_step
from ghost_logs.version import SOFTWARE_VERSION

__all__ = ["EpisodeWriter", "partial_files", "camera_info_msg", "encode_color", "header", "points_msg", "transform_msg"]

PROFILE = "ros2"
PARTIAL_SUFFIX = ".partial"  # a writer's temporary file: `.<name>.<token>.partial`


class EpisodeWriter:
    """Write one episode: construct (checks the arguments, writes nothing), open, write steps, then
    end with exactly one of :meth:`finish`, :meth:`abort` or :meth:`discard`.

    As a context manager it opens on entry; leaving the block by an exception aborts (the steps so
    far are kept as an ``incomplete`` episode, the failure in the record), leaving it normally
    without an explicit end finishes with no outcome.

    >>> with EpisodeWriter(path, info, cameras=[cam]) as w:      # doctest: +SKIP
    ...     w.write_step(keypoints=kp, gripper_opening_m=0.04, color={"left": rgb}, depth_mm={"left": d})
    ...     w.finish(EpisodeOutcome(success=True, steps_completed=2, steps_total=2, score=1.0))

    The file is written under a hidden temporary name beside ``path`` (:func:`partial_files`) and
    appears under ``path`` only when the writer ends with steps kept, so a killed writer never leaves
    a file under the episode's name.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        info: EpisodeInfo,
        cameras: list[CameraSpec] = (),  # type: ignore[assignment]
        *,
        start_time_ns: int | None = None,
        chunk_size: int = 1 << 20,
        small_chunk_steps: int = 15,
        jpeg_quality: int = 90,
        overwrite: bool = False,
        recorded_at: str | None = None,
    ) -> None:
        if storage.is_url(path):  # Path() would fold `s3://b/k` into a local folder `s3:/b/k`
            raise WriterError(f"{path}: the writer writes local files; write the episode locally and upload it "
                              "with ghost_logs.storage.publish (`ghost sim record -w s3://…` does both)")
        self.path = Path(path)
        if self.path.exists() and not overwrite:  # refused early; open() checks again
            raise WriterError(f"{self.path}: already exists; pass overwrite=True or choose another path")
        if small_chunk_steps < 1:
            raise WriterError(f"small_chunk_steps must be >= 1, got {small_chunk_steps}")
        names = [c.name for c in cameras]
        if len(set(names)) != len(names):
            raise WriterError(f"camera names must be unique, got {names}")
        self._info = dataclasses.replace(info, extra=dict(info.extra))  # the caller's object stays the caller's
        self.cameras = {c.name: c for c in cameras}
        self.start_time_ns = time.time_ns() if start_time_ns is None else int(start_time_ns)
        self._outcome: EpisodeOutcome | None = None
        self._overwrite = overwrite
        self._chunk_size = chunk_size
        self._period_ns = 1e9 / info.fps
        self._jpeg_quality = jpeg_quality
        self._small_chunk_steps = small_chunk_steps
        self._step_times: list[int] = []
        self._small: list[tuple[int, int, bytes]] = []  # (channel id, log time ns, data)
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._keypoint_names = list(keypoint_names_for(info.embodiment))
        self._mounted_cameras = [c.name for c in cameras if not c.fixed]
        # Wall-clock date of the recording (ISO 8601; default now, to the second). A simulator
        # passes just the date so that re-recording a seed the same day gives the same bytes.
        self._recorded_at = recorded_at or _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        self._closed = False
        self._io_lock = threading.RLock()  # serialises steps written on a worker thread with the end
        self._broken: BaseException | None = None  # the file system failed: leave the file for `recover`
        self.status = "new"  # -> recording -> complete | incomplete | unclosed | discarded
        self.kept_path: Path | None = None  # where the recording is now (None: nothing kept)
        self._write_path: Path | None = None

    @property
    def outcome(self) -> EpisodeOutcome | None:
        """The outcome given to :meth:`finish` (read-only: an open writer is not changed from outside)."""
        return self._outcome

    @property
    def info(self) -> EpisodeInfo:
        """The episode's info as given (a copy); what the record adds comes through :meth:`finish`."""
        return self._info

    def open(self) -> EpisodeWriter:
        """Create the temporary file and write the header, calibration and instruction; returns self."""
        if self.status != "new":
            raise WriterError(f"{self.path}: the writer was already opened ({self.status}); use a new EpisodeWriter")
        if self.path.exists() and not self._overwrite:
            raise WriterError(f"{self.path}: already exists; pass overwrite=True or choose another path")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._write_path, self._file = _create_partial(self.path)
        self.status = "recording"
        try:
            self._mcap = McapWriter(
                self._file, chunk_size=self._chunk_size, compression=CompressionType.ZSTD,
                index_types=IndexType.ALL, use_chunking=True, use_statistics=True, use_summary_offsets=True,
                enable_crcs=True, enable_data_crcs=True,  # chunk, summary and data-section CRCs: readers verify all
            )
            self._mcap.start(profile=PROFILE, library=f"ghost-platform {SOFTWARE_VERSION}")
            self._mcap.add_metadata(EPISODE_START_METADATA, self._record("recording"))
            self._write_static()
        except BaseException:
            self.discard()  # nothing of the user's is in it yet
            raise
        return self

    # ----------------------------------------------------------------- channels and low level
    def _channel(self, topic: str, typename: str, latched: bool = False) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(typename)
            if sid is None:
                sid = self._mcap.register_schema(typename, "ros2msg", m.schema_text(typename))
                self._schemas[typename] = sid
            meta = {"offered_qos_profiles": LATCHED_QOS} if latched else {}
            cid = self._mcap.register_channel(topic, "cdr", sid, meta)
            self._channels[topic] = cid
        return cid

    def _write_now(self, topic: str, typename: str, msg: object, t_ns: int, latched: bool = False) -> None:
        self._mcap.add_message(self._channel(topic, typename, latched), t_ns, m.serialize(msg, typename), t_ns)

    def _queue_small(self, topic: str, typename: str, msg: object, t_ns: int) -> None:
        self._small.append((self._channel(topic, typename), t_ns, m.serialize(msg, typename)))

    def _flush_small(self) -> None:
        """Finish the image chunk, then write buffered small messages as their own chunk."""
        self._mcap.flush()
        for cid, t_ns, data in self._small:
            self._mcap.add_message(cid, t_ns, data, t_ns)
        self._small.clear()
        self._mcap.flush()  # also flushes the file object: a kill after this loses nothing before it

    def _write_static(self) -> None:
        t0 = self.start_time_ns
        TF = m.typestore().types[m.T_TF]
        if self.cameras:
            for cam in self.cameras.values():
                self._write_now(m.camera_info_topic(cam.name), m.T_CAMERA_INFO, camera_info_msg(cam, t0), t0, True)
            tfs = [transform_msg(c.T_parent_optical, t0, c.parent_frame, m.optical_frame(c.name))
                   for c in self.cameras.values()]
            self._write_now(m.TOPIC_TF_STATIC, m.T_TF, TF(transforms=tfs), t0, True)
        if self._info.instruction:
            String = m.typestore().types[m.T_STRING]
            self._write_now(m.TOPIC_LANGUAGE, m.T_STRING, String(data=self._info.instruction), t0, True)
        self._mcap.flush()

    def _record(self, status: str, failure: str = "") -> dict[str, str]:
        outcome = self._outcome
        if failure:
            base = outcome or EpisodeOutcome()
            reason = f"{base.failure_reason}; {failure}" if base.failure_reason else failure
            outcome = EpisodeOutcome(base.success, base.steps_completed, base.steps_total, base.score, reason)
        return encode_record(
            self._info, outcome, status=status, num_steps=len(self._step_times),
            start_time_ns=self.start_time_ns,
            end_time_ns=self._step_times[-1] if self._step_times else self.start_time_ns,
            cameras=list(self.cameras), recorded_at=self._recorded_at, software_version=SOFTWARE_VERSION,
        )

    def _check_open(self) -> None:
        if self._broken is not None:
            raise WriterError(f"{self.path}: an earlier write failed ({self._broken}); the recording is left "
                              f"for `ghost logs recover {self._write_path} OUT.mcap`")
        if self.status == "new":
            raise WriterError(f"{self.path}: the writer is not open yet; call open() or use it in a `with` block")
        if self._closed:
            raise WriterError(f"{self.path}: the writer has ended ({self.status}); use a new EpisodeWriter")

    # ----------------------------------------------------------------- public API
    @property
    def num_steps(self) -> int:
        return len(self._step_times)

    def step_time_ns(self, step: int) -> int:
        """Log time of an already written step."""
        if not 0 <= step < len(self._step_times):
            raise WriterError(f"step {step} has not been written yet (have {len(self._step_times)} steps)")
        return self._step_times[step]

    def write_step(
        self,
        *,
        keypoints: np.ndarray,
        gripper_opening_m: float,
        gripper_closed: bool | None = None,
        keypoint_source: str = "fk",
        keypoint_confidence: np.ndarray | None = None,
        color: dict[str, np.ndarray] | None = None,
        depth_mm: dict[str, np.ndarray] | None = None,
        joints: JointState | None = None,
        action: np.ndarray | None = None,
        ee_pose: np.ndarray | None = None,
        log_time_ns: int | None = None,
        expert_action: np.ndarray | None = None,
        intervention: bool | None = None,
        recovery: str = "",
    ) -> int:
        """Write one step; returns its index. Nothing is written when any argument is refused.

        ``keypoints`` (4, 3) m in world; ``color[cam]`` (H, W, 3) uint8 RGB; ``depth_mm[cam]``
        (H, W) uint16 millimetres; ``action`` (10,) the executed command; ``expert_action`` (10,) the
        expert's command at this state when it is not the executed one (``/action/expert``: DART
        noise, a relabelled rollout); ``intervention``: whether a human had taken over at this step
        (``/intervention``; None writes nothing); ``recovery``: the kind of recovery the step belongs
        to (``/recovery``, nothing written when ""); ``ee_pose`` (4, 4) ``T_world_ee``. The log time
        defaults to ``start_time_ns + round(k * 1e9 / fps)`` and must increase step to step.
        """
        self._check_open()
        step = validate_step(
            self.path.name, len(self._step_times), self._step_times[-1] if self._step_times else None,
            start_time_ns=self.start_time_ns, period_ns=self._period_ns, cameras=self.cameras,
            mounted_cameras=self._mounted_cameras, keypoints=keypoints, gripper_opening_m=gripper_opening_m, gripper_closed=gripper_closed,
            keypoint_source=keypoint_source, keypoint_confidence=keypoint_confidence, color=color or {},
            depth_mm=depth_mm or {}, joints=joints, action=action, ee_pose=ee_pose, log_time_ns=log_time_ns,
            expert_action=expert_action, intervention=intervention, recovery=recovery,
        )
        with self._io_lock:  # a close from another thread (Ctrl-C in the main one) waits for this step
            self._check_open()
            images, small = step_messages(step, self._channel, cameras=self.cameras, embodiment=self._info.embodiment,
                                          keypoint_names=self._keypoint_names, jpeg_quality=self._jpeg_quality)
            with sigint_held():
                self._commit_step(step.t_ns, images, small)
        return step.index

    def _commit_step(self, t_ns: int, images: list[tuple[int, int, bytes]], small: list[tuple[int, int, bytes]]) -> None:
        """Hand the step to the file. An OSError here (disk full) leaves the file for ``recover``."""
        try:
            for cid, t, data in images:
                self._mcap.add_message(cid, t, data, t)
            self._small.extend(small)
            self._step_times.append(t_ns)
            if len(self._step_times) % self._small_chunk_steps == 0:
                self._flush_small()
        except OSError as exc:
            self._fail(exc, f"writing step {len(self._step_times)}")

    def _fail(self, exc: OSError, what: str) -> None:
        self._broken = exc
        self.status = "unclosed"
        self.kept_path = self._write_path
        with contextlib.suppress(OSError):
            self._file.close()
        raise WriterError(
            f"{self.path}: {what} failed ({exc.strerror or exc}); the recording is kept unclosed at "
            f"{self._write_path}: free space, then `ghost logs recover {self._write_path} OUT.mcap` "
            "keeps every complete chunk"
        ) from exc

    def _time_of(self, step: int, log_time_ns: int | None, what: str) -> int:
        if log_time_ns is not None:
            return int(log_time_ns)
        if step < len(self._step_times):
            return self._step_times[step]
        raise WriterError(f"{self.path.name}: {what} refers to step {step}, but only {len(self._step_times)} steps are written")

    def write_subgoal(self, subgoal: SubGoal) -> None:
        self._check_open()
        t_ns = self._time_of(subgoal.step, subgoal.log_time_ns, f"sub-goal {subgoal.index}")
        msg = m.typestore().types[m.T_SUBGOAL](
            header=header(t_ns, "world"), index=subgoal.index, label=subgoal.label, step=subgoal.step,
            source=subgoal.source, names=self._keypoint_names, keypoints=points_msg(subgoal.keypoints),
        )
        self._queue_small(m.TOPIC_SUBGOALS, m.T_SUBGOAL, msg, t_ns)

    def write_outcome(self, outcome: StepOutcome) -> None:
        self._check_open()
        t_ns = self._time_of(outcome.step, outcome.log_time_ns, f"outcome of task step {outcome.subgoal_index}")
        msg = m.typestore().types[m.T_OUTCOME](
            header=header(t_ns, ""), subgoal_index=outcome.subgoal_index, label=outcome.label, step=outcome.step,
            success=bool(outcome.success), failure_reason=outcome.failure_reason,
        )
        self._queue_small(m.TOPIC_EVENTS, m.T_OUTCOME, msg, t_ns)

    def write_goal_prediction(self, pred: GoalPrediction) -> None:
        self._check_open()
        t_ns = self._time_of(pred.step, pred.log_time_ns, "goal prediction")
        msg = m.typestore().types[m.T_GOAL](
            header=header(t_ns, "world"), policy=pred.policy, step=pred.step, subgoal_index=pred.subgoal_index,
            weights=pred.weights.astype(np.float32), means=points_msg(pred.means), sampled=points_msg(pred.sampled),
            target=[] if pred.target is None else points_msg(pred.target), sigma_m=float(pred.sigma_m),
            nll=float(pred.nll),
        )
        self._queue_small(m.TOPIC_GOAL, m.T_GOAL, msg, t_ns)

    def write_language(self, text: str, log_time_ns: int | None = None) -> None:
        """A new instruction from now on (the episode's own instruction is written at open)."""
        self._check_open()
        if log_time_ns is not None:
            t_ns = int(log_time_ns)
        else:
            t_ns = self._step_times[-1] if self._step_times else self.start_time_ns
        self._queue_small(m.TOPIC_LANGUAGE, m.T_STRING, m.typestore().types[m.T_STRING](data=text), t_ns)

    def finish(self, outcome: EpisodeOutcome | None = None, *, extra: Mapping[str, str] | None = None) -> Path:
        """End as a ``complete`` episode: the remaining messages, the step clock, the ``ghost.episode``
        record (``outcome``; ``extra`` added to the info's ``extra`` fields) and the summary; then
        the file takes its name. Returns ``path``."""
        with self._io_lock:
            self._check_open()
            if outcome is not None and not isinstance(outcome, EpisodeOutcome):
                raise WriterError(f"{self.path}: outcome must be an EpisodeOutcome, got {type(outcome).__name__}")
            self._outcome = outcome
            if extra:
                self._info = dataclasses.replace(self._info, extra={**self._info.extra, **extra})
            with sigint_held():
                self._end("complete")
        return self.path

    def abort(self, failure: BaseException | str) -> Path | None:
        """End after a failure: the steps so far are kept as a valid ``incomplete`` episode with
        ``failure`` (an exception or a reason) in the record; with no step written, nothing is kept.

        Returns where the episode now is: ``path``, ``<stem>.interrupted.mcap`` beside an episode
        being replaced, the temporary file left unclosed for ``ghost logs recover`` when the file
        system failed too, or None when nothing was kept. An exception gets a note saying so. A
        writer that has ended already is left as it is."""
        with self._io_lock:
            if self.status != "recording" or self._broken is not None:
                return self.kept_path
            if not self._step_times:
                self.discard()  # nothing was recorded: a rerun finds no file in its way
                return None
            with sigint_held(), contextlib.suppress(WriterError):  # the file system failed too: kept unclosed
                self._end("incomplete", _failure_text(failure))
        if isinstance(failure, BaseException) and self.kept_path is not None:
            failure.add_note(f"the {self.num_steps} steps recorded so far are kept as an incomplete episode in "
                             f"{self.kept_path}" if self.status == "incomplete" else
                             f"the recording is left unclosed at {self.kept_path}; `ghost logs recover` keeps its "
                             "complete chunks")
        return self.kept_path

    def _end(self, status: str, failure: str = "") -> None:
        try:
            self._flush_small()
            times = np.asarray(self._step_times, dtype="<i8")
            self._mcap.add_attachment(
                create_time=self.start_time_ns, log_time=self.start_time_ns, name=STEP_TIMES_ATTACHMENT,
                media_type="application/octet-stream", data=times.tobytes(),
            )
            self._mcap.add_metadata(EPISODE_METADATA, self._record(status, failure))
            self._mcap.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
        except OSError as exc:
            self._fail(exc, "closing the episode")
        self._closed = True
        self.status = status
        self.kept_path = self._publish(status)

    def _publish(self, status: str) -> Path:
        """Give the closed temporary file its name (made durable with the folder's fsync)."""
        path = self._rename(status)
        with contextlib.suppress(OSError):  # best effort: not every file system syncs folders
            fd = os.open(path.parent, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        return path

    def _rename(self, status: str) -> Path:
        """A complete episode replaces an older one only with ``overwrite``; an incomplete one never
        replaces anything: beside an existing episode it is kept as ``<stem>.interrupted.mcap``."""
        tmp = self._write_path
        assert tmp is not None
        if status == "complete" and self._overwrite:
            os.replace(tmp, self.path)
            return self.path
        if _rename_no_clobber(tmp, self.path):
            return self.path
        if status == "complete":
            raise WriterError(f"{self.path}: appeared while this episode was being written (another writer?); "
                              f"this recording is kept complete at {tmp}")
        aside = self.path.with_name(f"{self.path.name.removesuffix('.mcap')}.interrupted.mcap")
        os.replace(tmp, aside)
        return aside

    def discard(self) -> None:
        """Stop and remove the file. The only way a recording with steps is deleted: call it explicitly."""
        self._closed = True
        self.status = "discarded"
        self.kept_path = None
        if self._write_path is None:
            return
        with contextlib.suppress(OSError):
            self._file.close()
        self._write_path.unlink(missing_ok=True)

    def __enter__(self) -> EpisodeWriter:
        return self.open() if self.status == "new" else self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self.status != "recording":
            return  # ended inside the block (finish / abort / discard), or the file system failed
        if exc is None:
            self.finish()
            return
        self.abort(exc)


def _failure_text(failure: BaseException | str) -> str:
    if isinstance(failure, str):
        return failure.splitlines()[0][:500] if failure else "aborted"
    what = "interrupted (Ctrl-C)" if isinstance(failure, KeyboardInterrupt) else f"{type(failure).__name__}: {failure}"
    return f"recording ended by an error: {what}".splitlines()[0][:500]


def partial_files(path: str | os.PathLike[str]) -> list[Path]:
    """The temporary files of writers of ``path`` that are still writing or were killed: hidden
    ``.<name>.<token>.partial`` beside it (``ghost logs recover`` salvages a killed one)."""
    p = Path(path)
    return sorted(p.parent.glob(f".{glob.escape(p.name)}.*{PARTIAL_SUFFIX}"))


def _create_partial(path: Path) -> tuple[Path, io.BufferedWriter]:
    """A new temporary file beside ``path``, created exclusively (two writers never share one)."""
    while True:
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}{PARTIAL_SUFFIX}")
        try:
            return tmp, open(tmp, "xb")  # noqa: SIM115 - closed by the writer's end
        except FileExistsError:
            continue


def _rename_no_clobber(src: Path, dst: Path) -> bool:
    """Rename ``src`` to ``dst`` unless ``dst`` exists (atomically where hard links work)."""
    try:
        os.link(src, dst)
    except FileExistsError:
        return False
    except OSError:  # no hard links on this file system: check, then rename
        if dst.exists():
            return False
        os.replace(src, dst)
        return True
    src.unlink()
    return True
