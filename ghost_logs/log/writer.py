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
"""

from __future__ import annotations

import datetime as _dt
import io
import os
import time
from pathlib import Path
from types import TracebackType

import cv2
import numpy as np
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from ghost_logs.errors import WriterError
from ghost_logs.geometry import quat_xyzw_from_matrix
from ghost_logs.log import messages as m
from ghost_logs.log.records import (
    EPISODE_METADATA,
    EPISODE_START_METADATA,
    KEYPOINT_SOURCES,
    STEP_TIMES_ATTACHMENT,
    CameraSpec,
    EpisodeInfo,
    EpisodeOutcome,
    GoalPrediction,
    JointState,
    StepOutcome,
    SubGoal,
    as_finite,
    as_keypoints,
    encode_record,
    keypoint_names_for,
)
from ghost_logs.version import SOFTWARE_VERSION

PROFILE = "ros2"
# When the caller does not say, a gripper narrower than this counts as closed (ViperX: 0-0.07 m).
CLOSED_BELOW_M = 0.01
# Static topics are latched (transient local) so `ros2 bag play` republishes them to late joiners.
_LATCHED_QOS = (
    "- history: 1\n  depth: 1\n  reliability: 1\n  durability: 1\n"
    "  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  liveliness: 1\n  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  avoid_ros_namespace_conventions: false\n"
)


def _stamp(t_ns: int) -> object:
    Time = m.typestore().types["builtin_interfaces/msg/Time"]
    return Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def header(t_ns: int, frame_id: str) -> object:
    Header = m.typestore().types["std_msgs/msg/Header"]
    return Header(stamp=_stamp(t_ns), frame_id=frame_id)


def points_msg(points: np.ndarray) -> list[object]:
    Point = m.typestore().types["geometry_msgs/msg/Point"]
    return [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in np.asarray(points).reshape(-1, 3)]


def transform_msg(T: np.ndarray, t_ns: int, parent: str, child: str) -> object:
    ts = m.typestore().types
    x, y, z, w = (float(c) for c in quat_xyzw_from_matrix(T[:3, :3]))
    return ts["geometry_msgs/msg/TransformStamped"](
        header=header(t_ns, parent),
        child_frame_id=child,
        transform=ts["geometry_msgs/msg/Transform"](
            translation=ts["geometry_msgs/msg/Vector3"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
            rotation=ts["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
        ),
    )


def camera_info_msg(cam: CameraSpec, t_ns: int) -> object:
    R = np.eye(3)
    return m.typestore().types[m.T_CAMERA_INFO](
        header=header(t_ns, m.optical_frame(cam.name)),
        height=cam.height, width=cam.width, distortion_model="plumb_bob",
        d=np.asarray(cam.D, dtype=np.float64), k=cam.K.reshape(9).astype(np.float64),
        r=R.reshape(9), p=cam.P.reshape(12).astype(np.float64), binning_x=0, binning_y=0,
        roi=m.typestore().types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )


def encode_color(rgb: np.ndarray, fmt: str, jpeg_quality: int) -> bytes:
    """RGB (H, W, 3) uint8 -> jpeg/png bytes (OpenCV encodes BGR)."""
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    if fmt == "png":
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    else:
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    if not ok:  # pragma: no cover - OpenCV refuses only broken arrays, which validation catches
        raise WriterError(f"could not encode a {rgb.shape} image as {fmt}")
    return buf.tobytes()


class EpisodeWriter:
    """Write one episode. Use as a context manager; an exception inside the block removes the file.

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
            )
            self._mcap.start(profile=PROFILE, library=f"ghost-platform {SOFTWARE_VERSION}")
            self._mcap.add_metadata(EPISODE_START_METADATA, self._record("recording"))
            self._write_static()
        except BaseException:
            self.abort()
            raise

    # ----------------------------------------------------------------- channels and low level
    def _channel(self, topic: str, typename: str, latched: bool = False) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(typename)
            if sid is None:
                sid = self._mcap.register_schema(typename, "ros2msg", m.schema_text(typename))
                self._schemas[typename] = sid
            meta = {"offered_qos_profiles": _LATCHED_QOS} if latched else {}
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

    def _record(self, status: str) -> dict[str, str]:
        return encode_record(
            self.info, self.outcome, status=status, num_steps=len(self._step_times),
            start_time_ns=self.start_time_ns,
            end_time_ns=self._step_times[-1] if self._step_times else self.start_time_ns,
            cameras=list(self.cameras), recorded_at=self._recorded_at, software_version=SOFTWARE_VERSION,
        )

    def _check_open(self) -> None:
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
        k = len(self._step_times)
        where = f"{self.path.name} step {k}"
        color, depth_mm = color or {}, depth_mm or {}
        # --- validate everything first
        kp = as_keypoints(keypoints, where)
        if keypoint_source not in KEYPOINT_SOURCES:
            raise WriterError(f"{where}: keypoint_source {keypoint_source!r} is not one of {', '.join(KEYPOINT_SOURCES)}")
        conf = np.ones(4) if keypoint_confidence is None else as_finite(keypoint_confidence, f"{where} confidence", (4,))
        if np.any((conf < 0) | (conf > 1)):
            raise WriterError(f"{where}: keypoint confidence must lie in [0, 1], got {conf.tolist()}")
        opening = float(gripper_opening_m)
        if not np.isfinite(opening):
            raise WriterError(f"{where}: gripper_opening_m is {opening}")
        closed = bool(gripper_closed) if gripper_closed is not None else opening < CLOSED_BELOW_M
        t_ns = self.start_time_ns + round(k * self._period_ns) if log_time_ns is None else int(log_time_ns)
        if self._step_times and t_ns <= self._step_times[-1]:
            raise WriterError(
                f"{where}: log time {t_ns} ns is not after the previous step's {self._step_times[-1]} ns; "
                "step times must increase"
            )
        if t_ns < self.start_time_ns:
            raise WriterError(f"{where}: log time {t_ns} ns is before the episode start {self.start_time_ns} ns")
        for kind, images, dtype, ndim in (("colour", color, np.uint8, 3), ("depth", depth_mm, np.uint16, 2)):
            for cam, img in images.items():
                spec = self.cameras.get(cam)
                if spec is None:
                    raise WriterError(
                        f"{where}: {kind} image for camera {cam!r}, which has no calibration; "
                        f"pass a CameraSpec for it when opening the writer (calibrated: {sorted(self.cameras) or 'none'})"
                    )
                img = np.asarray(img)
                want = (spec.height, spec.width, 3) if ndim == 3 else (spec.height, spec.width)
                if img.dtype != dtype or img.shape != want:
                    raise WriterError(
                        f"{where}: {kind} image for {cam!r} must be {np.dtype(dtype).name} of shape {want}, "
                        f"got {img.dtype} {img.shape}"
                    )
                if ndim == 2 and not spec.has_depth:
                    raise WriterError(f"{where}: camera {cam!r} was declared without depth (has_depth=False)")
        if action is not None:
            action = as_finite(action, f"{where} action", (10,))
        if ee_pose is not None:
            ee_pose = as_finite(ee_pose, f"{where} ee_pose", (4, 4))
        elif self._mounted_cameras:
            raise WriterError(
                f"{where}: cameras {self._mounted_cameras} are mounted on the gripper, so every step needs ee_pose"
            )
        if joints is not None:
            pos = as_finite(joints.position, f"{where} joint positions").reshape(-1)
            if len(pos) != len(joints.names):
                raise WriterError(f"{where}: {len(joints.names)} joint names but {len(pos)} positions")

        # --- then write: images now (image chunks), the rest buffered for the small chunk
        ts = m.typestore().types
        for cam, rgb in color.items():
            spec = self.cameras[cam]
            msg = ts[m.T_COMPRESSED_IMAGE](
                header=header(t_ns, m.optical_frame(cam)), format=spec.color_format,
                data=np.frombuffer(encode_color(np.ascontiguousarray(rgb), spec.color_format, self._jpeg_quality), np.uint8),
            )
            self._write_now(m.color_topic(cam), m.T_COMPRESSED_IMAGE, msg, t_ns)
        for cam, depth in depth_mm.items():
            depth = np.ascontiguousarray(depth, dtype="<u2")
            msg = ts[m.T_IMAGE](
                header=header(t_ns, m.optical_frame(cam)), height=depth.shape[0], width=depth.shape[1],
                encoding="16UC1", is_bigendian=0, step=depth.shape[1] * 2, data=depth.view(np.uint8).reshape(-1),
            )
            self._write_now(m.depth_topic(cam), m.T_IMAGE, msg, t_ns)
        if joints is not None:
            def arr(x: np.ndarray | None) -> np.ndarray:
                return np.zeros(0) if x is None else np.asarray(x, dtype=np.float64).reshape(-1)
            msg = ts[m.T_JOINT_STATE](
                header=header(t_ns, ""), name=list(joints.names), position=arr(joints.position),
                velocity=arr(joints.velocity), effort=arr(joints.effort),
            )
            self._queue_small(m.TOPIC_JOINTS, m.T_JOINT_STATE, msg, t_ns)
        if action is not None:
            msg = ts[m.T_ACTION](
                header=header(t_ns, "world"), position_m=action[0:3].copy(), rotation_6d=action[3:9].copy(),
                gripper_opening_m=float(action[9]),
            )
            self._queue_small(m.TOPIC_ACTION, m.T_ACTION, msg, t_ns)
        if ee_pose is not None:
            tf = ts[m.T_TF](transforms=[transform_msg(ee_pose, t_ns, "world", "ee")])
            self._queue_small(m.TOPIC_TF, m.T_TF, tf, t_ns)
        kp_msg = ts[m.T_KEYPOINTS](
            header=header(t_ns, "world"), embodiment=self.info.embodiment, source=keypoint_source,
            names=self._keypoint_names, points=points_msg(kp), confidence=conf.astype(np.float32),
            gripper_opening_m=opening, gripper_closed=closed,
        )
        self._queue_small(m.TOPIC_KEYPOINTS, m.T_KEYPOINTS, kp_msg, t_ns)  # last: marks the step complete
        self._step_times.append(t_ns)
        if len(self._step_times) % self._small_chunk_steps == 0:
            self._flush_small()
        return k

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
        if self._closed:
            return self.path
        try:
            self._flush_small()
            times = np.asarray(self._step_times, dtype="<i8")
            self._mcap.add_attachment(
                create_time=self.start_time_ns, log_time=self.start_time_ns, name=STEP_TIMES_ATTACHMENT,
                media_type="application/octet-stream", data=times.tobytes(),
            )
            self._mcap.add_metadata(EPISODE_METADATA, self._record("complete"))
            self._mcap.finish()
            self._file.close()
            if self._write_path != self.path:
                os.replace(self._write_path, self.path)
        except BaseException:
            self.abort()
            raise
        self._closed = True
        return self.path

    def abort(self) -> None:
        """Stop and remove the file: nothing half-written is left behind."""
        self._closed = True
        try:
            self._file.close()
        except Exception:  # pragma: no cover - closing a broken stream is best effort
            pass
        self._write_path.unlink(missing_ok=True)

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
