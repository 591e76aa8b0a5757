"""``EpisodeWriter``: one episode -> one ``.mcap`` file (ROS 2 CDR, zstd chunks, indexed, summarised).

File layout, chosen so that a crash loses little and a reader touches little:

* the first chunk holds only calibration (``camera_info``, ``/tf_static``) and the instruction;
* images go into *image chunks* cut by size (``chunk_size``);
* every other per-step topic is buffered and written as a *small chunk* every
  ``small_chunk_steps`` steps, right after the image chunk in progress is finished. A small chunk
  that is on disk therefore implies every image of its steps is on disk too, and analysis that
  needs no pixels (the catalog) decompresses the small chunks only;
* within a step the keypoints message is written last: it marks the step complete for ``recover``.

Validation happens before anything of the call is written, so a refused call leaves the file as
it was, and the writer can go on.

Nothing recorded is deleted by an error: leaving the ``with`` block by an exception (a refused
call, Ctrl-C, a bug in the caller) closes the file as a valid **incomplete** episode holding every
step written so far, with the failure in the record's ``failure_reason``. Only :meth:`discard`
removes a file. A step is committed with SIGINT held off (main thread), so Ctrl-C never tears a
step in half. When the file system itself fails (disk full), the file is left unclosed for
``ghost logs recover``, which keeps every complete chunk.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import io
import os
import time
from pathlib import Path
from types import TracebackType

import numpy as np
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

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
from ghost_logs.log.step_input import StepInput, sigint_held, validate_step
from ghost_logs.version import SOFTWARE_VERSION

__all__ = ["EpisodeWriter", "camera_info_msg", "encode_color", "header", "points_msg", "transform_msg"]

PROFILE = "ros2"
class EpisodeWriter:
    """Write one episode. Use as a context manager; an exception inside the block closes the file as
    an ``incomplete`` episode (the steps so far, the failure in the record); :meth:`discard` removes it.

    >>> with EpisodeWriter(path, info, cameras=[cam]) as w:      # doctest: +SKIP
    ...     w.write_step(keypoints=kp, gripper_opening_m=0.04, color={"left": rgb}, depth_mm={"left": d})
    ...     w.outcome = EpisodeOutcome(success=True, steps_completed=2, steps_total=2, score=1.0)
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
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise WriterError(f"{self.path}: already exists; pass overwrite=True or choose another path")
        if small_chunk_steps < 1:
            raise WriterError(f"small_chunk_steps must be >= 1, got {small_chunk_steps}")
        names = [c.name for c in cameras]
        if len(set(names)) != len(names):
            raise WriterError(f"camera names must be unique, got {names}")
        self.info = info
        self.cameras = {c.name: c for c in cameras}
        self.start_time_ns = time.time_ns() if start_time_ns is None else int(start_time_ns)
        self.outcome: EpisodeOutcome | None = None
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
        self._broken: BaseException | None = None  # the file system failed: leave the file for `recover`
        self.status = "recording"  # -> complete | incomplete | unclosed | discarded
        self.kept_path: Path | None = None  # where an interrupted recording was kept

        self.path.parent.mkdir(parents=True, exist_ok=True)
        # Replacing an episode writes beside it and swaps at close, so a failed re-recording keeps the old one.
        replacing = overwrite and self.path.exists()
        self._write_path = self.path.with_name(f".{self.path.name}.partial") if replacing else self.path
        try:  # "x": two recorders given one path must not clobber each other's episode
            self._file: io.BufferedWriter = open(self._write_path, "wb" if replacing else "xb")  # noqa: SIM115
        except FileExistsError:
            raise WriterError(f"{self.path}: already exists; pass overwrite=True or choose another path") from None
        try:
            self._mcap = McapWriter(
                self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD,
                index_types=IndexType.ALL, use_chunking=True, use_statistics=True, use_summary_offsets=True,
                enable_crcs=True, enable_data_crcs=True,  # chunk, summary and data-section CRCs: readers verify all
            )
            self._mcap.start(profile=PROFILE, library=f"ghost-platform {SOFTWARE_VERSION}")
            self._mcap.add_metadata(EPISODE_START_METADATA, self._record("recording"))
            self._write_static()
        except BaseException:
            self.discard()  # nothing of the user's is in it yet
            raise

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
        if self.info.instruction:
            String = m.typestore().types[m.T_STRING]
            self._write_now(m.TOPIC_LANGUAGE, m.T_STRING, String(data=self.info.instruction), t0, True)
        self._mcap.flush()

    def _record(self, status: str, failure: str = "") -> dict[str, str]:
        outcome = self.outcome
        if failure:
            base = outcome or EpisodeOutcome()
            reason = f"{base.failure_reason}; {failure}" if base.failure_reason else failure
            outcome = EpisodeOutcome(base.success, base.steps_completed, base.steps_total, base.score, reason)
        return encode_record(
            self.info, outcome, status=status, num_steps=len(self._step_times),
            start_time_ns=self.start_time_ns,
            end_time_ns=self._step_times[-1] if self._step_times else self.start_time_ns,
            cameras=list(self.cameras), recorded_at=self._recorded_at, software_version=SOFTWARE_VERSION,
        )

    def _check_open(self) -> None:
        if self._broken is not None:
            raise WriterError(f"{self.path}: an earlier write failed ({self._broken}); the recording is left "
                              f"for `ghost logs recover {self._write_path} OUT.mcap`")
        if self._closed:
            raise WriterError(f"{self.path}: the writer is closed; open a new EpisodeWriter")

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
    ) -> int:
        """Write one step; returns its index. Nothing is written when any argument is refused.

        ``keypoints`` (4, 3) m in world; ``color[cam]`` (H, W, 3) uint8 RGB; ``depth_mm[cam]``
        (H, W) uint16 millimetres; ``action`` (10,); ``ee_pose`` (4, 4) ``T_world_ee``. The log time
        defaults to ``start_time_ns + round(k * 1e9 / fps)`` and must increase step to step.
        """
        self._check_open()
        step = validate_step(
            self.path.name, len(self._step_times), self._step_times[-1] if self._step_times else None,
            start_time_ns=self.start_time_ns, period_ns=self._period_ns, cameras=self.cameras,
            mounted_cameras=self._mounted_cameras, keypoints=keypoints, gripper_opening_m=gripper_opening_m, gripper_closed=gripper_closed,
            keypoint_source=keypoint_source, keypoint_confidence=keypoint_confidence, color=color or {},
            depth_mm=depth_mm or {}, joints=joints, action=action, ee_pose=ee_pose, log_time_ns=log_time_ns,
        )
        images, small = self._step_messages(step)
        with sigint_held():
            self._commit_step(step.t_ns, images, small)
        return step.index

    def _step_messages(self, s: StepInput) -> tuple[list[tuple[int, int, bytes]], list[tuple[int, int, bytes]]]:
        """The step's serialised messages: images (written at once, image chunks) and small topics
        (buffered for the small chunk, keypoints last: they mark the step complete)."""
        ts = m.typestore().types
        t_ns = s.t_ns
        images: list[tuple[int, int, bytes]] = []
        small: list[tuple[int, int, bytes]] = []

        def add(out: list[tuple[int, int, bytes]], topic: str, typename: str, msg: object) -> None:
            out.append((self._channel(topic, typename), t_ns, m.serialize(msg, typename)))

        for cam, rgb in s.color.items():
            spec = self.cameras[cam]
            data = encode_color(np.ascontiguousarray(rgb), spec.color_format, self._jpeg_quality)
            add(images, m.color_topic(cam), m.T_COMPRESSED_IMAGE, ts[m.T_COMPRESSED_IMAGE](
                header=header(t_ns, m.optical_frame(cam)), format=spec.color_format, data=np.frombuffer(data, np.uint8)))
        for cam, depth in s.depth_mm.items():
            depth = np.ascontiguousarray(depth, dtype="<u2")
            add(images, m.depth_topic(cam), m.T_IMAGE, ts[m.T_IMAGE](
                header=header(t_ns, m.optical_frame(cam)), height=depth.shape[0], width=depth.shape[1],
                encoding="16UC1", is_bigendian=0, step=depth.shape[1] * 2, data=depth.view(np.uint8).reshape(-1)))
        if s.joints is not None:
            def arr(x: np.ndarray | None) -> np.ndarray:
                return np.zeros(0) if x is None else np.asarray(x, dtype=np.float64).reshape(-1)
            add(small, m.TOPIC_JOINTS, m.T_JOINT_STATE, ts[m.T_JOINT_STATE](
                header=header(t_ns, ""), name=list(s.joints.names), position=arr(s.joints.position),
                velocity=arr(s.joints.velocity), effort=arr(s.joints.effort)))
        if s.action is not None:
            a = s.action
            add(small, m.TOPIC_ACTION, m.T_ACTION, ts[m.T_ACTION](
                header=header(t_ns, "world"), position_m=a[0:3].copy(), rotation_6d=a[3:9].copy(),
                gripper_opening_m=float(a[9])))
        if s.ee_pose is not None:
            add(small, m.TOPIC_TF, m.T_TF, ts[m.T_TF](transforms=[transform_msg(s.ee_pose, t_ns, "world", "ee")]))
        add(small, m.TOPIC_KEYPOINTS, m.T_KEYPOINTS, ts[m.T_KEYPOINTS](
            header=header(t_ns, "world"), embodiment=self.info.embodiment, source=s.source,
            names=self._keypoint_names, points=points_msg(s.keypoints), confidence=s.confidence.astype(np.float32),
            gripper_opening_m=s.opening_m, gripper_closed=s.closed))
        return images, small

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

    def close(self) -> Path:
        """Write the remaining messages, step times, the ``ghost.episode`` record and the summary."""
        if self._closed or self._broken is not None:
            return self.path
        with sigint_held():
            self._finish("complete")
        return self.path

    def close_incomplete(self, failure: str) -> Path | None:
        """Close as a valid ``incomplete`` episode with the steps so far and ``failure`` in the record.

        Returns where the episode now is (``None`` when the file system failed too; the file is
        then left unclosed for ``ghost logs recover``)."""
        if self._closed or self._broken is not None:
            return self.kept_path
        with sigint_held():
            try:
                self._finish("incomplete", failure)
            except WriterError:
                return self.kept_path
        return self.kept_path

    def _finish(self, status: str, failure: str = "") -> None:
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
        if self._write_path == self.path:
            self.kept_path = self.path
        elif status == "complete":
            os.replace(self._write_path, self.path)
            self.kept_path = self.path
        else:  # an interrupted re-recording: the old episode stays, the take is kept beside it
            stem = self.path.name.removesuffix(".mcap")
            self.kept_path = self.path.with_name(f"{stem}.interrupted.mcap")
            os.replace(self._write_path, self.kept_path)

    def discard(self) -> None:
        """Stop and remove the file. The only way a recording is deleted: call it explicitly."""
        self._closed = True
        self.status = "discarded"
        self.kept_path = None
        with contextlib.suppress(OSError):
            self._file.close()
        self._write_path.unlink(missing_ok=True)

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
            return
        what = "interrupted (Ctrl-C)" if isinstance(exc, KeyboardInterrupt) else f"{exc_type.__name__}: {exc}"
        kept = self.close_incomplete(f"recording ended by an error: {what}".splitlines()[0][:500])
        if exc is not None and kept is not None:
            exc.add_note(f"the {self.num_steps} steps recorded so far are kept as an incomplete episode in {kept}")
