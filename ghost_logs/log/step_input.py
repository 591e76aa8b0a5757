"""What ``EpisodeWriter.write_step`` accepts (every argument checked before anything is written), and
how a step is handed to the file (with Ctrl-C held off, so an interrupt never tears a step)."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from ghost_logs.errors import WriterError
from ghost_logs.log import messages as m
from ghost_logs.log.records import KEYPOINT_SOURCES, CameraSpec, JointState, as_finite, as_keypoints
from ghost_logs.log.ros import encode_color, header, points_msg, transform_msg

# When the caller does not say, a gripper narrower than this counts as closed (ViperX: 0-0.07 m).
CLOSED_BELOW_M = 0.01


@dataclass
class StepInput:
    """One validated step, ready to serialise."""

    index: int
    t_ns: int
    keypoints: np.ndarray      # (4, 3) m, world
    confidence: np.ndarray     # (4,)
    opening_m: float
    closed: bool
    source: str
    color: dict[str, np.ndarray]
    depth_mm: dict[str, np.ndarray]
    joints: JointState | None
    action: np.ndarray | None  # (10,)
    ee_pose: np.ndarray | None  # (4, 4) T_world_ee
    expert_action: np.ndarray | None = None  # (10,) the label, /action/expert (DART noise on ``action``, relabelling)
    intervention: bool | None = None         # /intervention
    recovery: str = ""                       # the kind of recovery this step belongs to ("" none)



def validate_step(
    file_name: str, k: int, previous_t_ns: int | None, *, start_time_ns: int, period_ns: float,
    cameras: dict[str, CameraSpec], mounted_cameras: list[str], keypoints: np.ndarray, gripper_opening_m: float,
    gripper_closed: bool | None, keypoint_source: str, keypoint_confidence: np.ndarray | None,
    color: dict[str, np.ndarray], depth_mm: dict[str, np.ndarray], joints: JointState | None,
    action: np.ndarray | None, ee_pose: np.ndarray | None, log_time_ns: int | None,
    expert_action: np.ndarray | None = None, intervention: bool | None = None, recovery: str = "",
) -> StepInput:
    """Step ``k`` of ``file_name`` checked and normalised; raises :class:`WriterError` first."""
    where = f"{file_name} step {k}"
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
    t_ns = start_time_ns + round(k * period_ns) if log_time_ns is None else int(log_time_ns)
    if previous_t_ns is not None and t_ns <= previous_t_ns:
        raise WriterError(
            f"{where}: log time {t_ns} ns is not after the previous step's {previous_t_ns} ns; "
            "step times must increase"
        )
    if t_ns < start_time_ns:
        raise WriterError(f"{where}: log time {t_ns} ns is before the episode start {start_time_ns} ns")
    _validate_images(where, cameras, color, depth_mm)
    if action is not None:
        action = as_finite(action, f"{where} action", (10,))
    if expert_action is not None:
        expert_action = as_finite(expert_action, f"{where} expert_action", (10,))
    if intervention is not None and not isinstance(intervention, bool | np.bool_):
        raise WriterError(f"{where}: intervention must be True, False or None, got {intervention!r}")
    if not isinstance(recovery, str):
        raise WriterError(f"{where}: recovery must be a string (the kind, or \"\"), got {type(recovery).__name__}")
    if ee_pose is not None:
        ee_pose = as_finite(ee_pose, f"{where} ee_pose", (4, 4))
    elif mounted_cameras:
        raise WriterError(
            f"{where}: cameras {mounted_cameras} are mounted on the gripper, so every step needs ee_pose"
        )
    if joints is not None:
        pos = as_finite(joints.position, f"{where} joint positions").reshape(-1)
        if len(pos) != len(joints.names):
            raise WriterError(f"{where}: {len(joints.names)} joint names but {len(pos)} positions")
    return StepInput(k, t_ns, kp, conf, opening, closed, keypoint_source, color, depth_mm, joints, action, ee_pose,
                     expert_action, None if intervention is None else bool(intervention), recovery)

def _validate_images(where: str, cameras: dict[str, CameraSpec], color: dict[str, np.ndarray],
                     depth_mm: dict[str, np.ndarray]) -> None:
    for kind, images, dtype, ndim in (("colour", color, np.uint8, 3), ("depth", depth_mm, np.uint16, 2)):
        for cam, img in images.items():
            spec = cameras.get(cam)
            if spec is None:
                raise WriterError(
                    f"{where}: {kind} image for camera {cam!r}, which has no calibration; "
                    f"pass a CameraSpec for it when opening the writer (calibrated: {sorted(cameras) or 'none'})"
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


def step_messages(
    s: StepInput, channel: Callable[[str, str], int], *, cameras: dict[str, CameraSpec], embodiment: str,
    keypoint_names: list[str], jpeg_quality: int,
) -> tuple[list[tuple[int, int, bytes]], list[tuple[int, int, bytes]]]:
    """The step's serialised messages: images (written at once, image chunks) and small topics
    (buffered for the small chunk, keypoints last: they mark the step complete)."""
    ts = m.typestore().types
    t_ns = s.t_ns
    images: list[tuple[int, int, bytes]] = []
    small: list[tuple[int, int, bytes]] = []

    def add(out: list[tuple[int, int, bytes]], topic: str, typename: str, msg: object) -> None:
        out.append((channel(topic, typename), t_ns, m.serialize(msg, typename)))

    for cam, rgb in s.color.items():
        spec = cameras[cam]
        data = encode_color(np.ascontiguousarray(rgb), spec.color_format, jpeg_quality)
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
    for topic, a in ((m.TOPIC_ACTION, s.action), (m.TOPIC_ACTION_EXPERT, s.expert_action)):
        if a is not None:
            add(small, topic, m.T_ACTION, ts[m.T_ACTION](
                header=header(t_ns, "world"), position_m=a[0:3].copy(), rotation_6d=a[3:9].copy(),
                gripper_opening_m=float(a[9])))
    if s.intervention is not None:
        add(small, m.TOPIC_INTERVENTION, m.T_BOOL, ts[m.T_BOOL](data=s.intervention))
    if s.recovery:
        add(small, m.TOPIC_RECOVERY, m.T_STRING, ts[m.T_STRING](data=s.recovery))
    if s.ee_pose is not None:
        add(small, m.TOPIC_TF, m.T_TF, ts[m.T_TF](transforms=[transform_msg(s.ee_pose, t_ns, "world", "ee")]))
    add(small, m.TOPIC_KEYPOINTS, m.T_KEYPOINTS, ts[m.T_KEYPOINTS](
        header=header(t_ns, "world"), embodiment=embodiment, source=s.source,
        names=keypoint_names, points=points_msg(s.keypoints), confidence=s.confidence.astype(np.float32),
        gripper_opening_m=s.opening_m, gripper_closed=s.closed))
    return images, small


@contextlib.contextmanager
def sigint_held() -> Iterator[None]:
    """Hold Ctrl-C off while a step or the close is handed to the file, then deliver it: an
    interrupt never leaves half a step. Only in the main thread with Python's default handler."""
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield
        return
    pending: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: pending.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if pending:
        raise KeyboardInterrupt
