"""What ``EpisodeWriter.write_step`` accepts (every argument checked before anything is written), and
how a step is handed to the file (with Ctrl-C held off, so an interrupt never tears a step)."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from ghost_logs.errors import WriterError
from ghost_logs.log.records import KEYPOINT_SOURCES, CameraSpec, JointState, as_finite, as_keypoints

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



def validate_step(
    file_name: str, k: int, previous_t_ns: int | None, *, start_time_ns: int, period_ns: float,
    cameras: dict[str, CameraSpec], mounted_cameras: list[str], keypoints: np.ndarray, gripper_opening_m: float,
    gripper_closed: bool | None, keypoint_source: str, keypoint_confidence: np.ndarray | None,
    color: dict[str, np.ndarray], depth_mm: dict[str, np.ndarray], joints: JointState | None,
    action: np.ndarray | None, ee_pose: np.ndarray | None, log_time_ns: int | None,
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
    return StepInput(k, t_ns, kp, conf, opening, closed, keypoint_source, color, depth_mm, joints, action, ee_pose)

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
