"""Small typed records that the writer takes and the reader returns.

Arrays are numpy; shapes and units are in the field names and docstrings. Records validate
themselves in ``__post_init__`` so a bad value is refused where it was made.
"""

from __future__ import annotations

import json
import math
import uuid
import zlib
from dataclasses import asdict, dataclass, field

import numpy as np

from ghost_logs.errors import WriterError

FORMAT_VERSION = "1.1"  # 1.1: episode records carry record_crc32
# Files of these versions were written before record checksums: their records are read without one.
UNSEALED_FORMAT_VERSIONS = ("1.0",)
EPISODE_METADATA = "ghost.episode"          # written at close, holds the outcome
EPISODE_START_METADATA = "ghost.episode_start"  # written at open; lets `recover` rebuild the record
STEP_TIMES_ATTACHMENT = "ghost.step_times_ns"   # little-endian int64 array, one per step
# MCAP metadata records carry no CRC, so the episode records carry their own: CRC32 (8 hex digits)
# of the canonical JSON of every other key and value.
RECORD_CRC_KEY = "record_crc32"

KINDS = ("teleop", "human", "rollout")
SOURCES = ("sim", "real")
ROBOT_KEYPOINT_NAMES = ("gripper_base", "left_fingertip", "right_fingertip", "grasp_center")
HUMAN_KEYPOINT_NAMES = ("palm", "thumb_tip", "index_tip", "grasp_center")
KEYPOINT_SOURCES = ("fk", "tracker", "annotation")
SUBGOAL_SOURCES = ("gripper", "annotation")
NUM_KEYPOINTS = 4


def keypoint_names_for(embodiment: str) -> tuple[str, ...]:
    return HUMAN_KEYPOINT_NAMES if embodiment.startswith("human") else ROBOT_KEYPOINT_NAMES


def as_keypoints(value: object, what: str) -> np.ndarray:
    """Validate and return a ``(4, 3)`` float64 keypoint array (metres, world)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (NUM_KEYPOINTS, 3):
        raise WriterError(f"{what}: expected 4 keypoints of shape (4, 3), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise WriterError(f"{what}: keypoints contain NaN or inf: {arr.tolist()}")
    return arr


def as_finite(value: object, what: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if shape is not None and arr.shape != shape:
        raise WriterError(f"{what}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise WriterError(f"{what}: contains NaN or inf")
    return arr


MOUNT_FRAMES = ("world", "ee")


def _check_rotation(T: np.ndarray, what: str) -> None:
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or not math.isclose(np.linalg.det(R), 1.0, abs_tol=1e-5):
        raise WriterError(f"{what} rotation is not orthonormal")


@dataclass
class CameraSpec:
    """A calibrated camera: pinhole intrinsics, distortion and pose of its optical frame.

    ``K`` (3, 3) pixels; ``D`` (5,) plumb_bob coefficients; ``has_depth`` says whether a registered
    16UC1 depth stream (millimetres, same intrinsics) is logged.

    A fixed camera (``parent_frame = "world"``) has ``T_world_optical`` (4, 4), mapping points in
    ``<name>_optical`` (z forward, x right, y down) to ``world``. A camera that moves with the
    gripper (a wrist camera) has ``parent_frame = "ee"`` and its mount ``T_parent_optical``
    instead; its world pose at step k is ``T_world_ee(k) @ T_parent_optical``, as in a ROS tf tree.
    """

    name: str
    K: np.ndarray
    width: int
    height: int
    T_world_optical: np.ndarray | None = None
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))
    has_depth: bool = True
    color_format: str = "jpeg"  # jpeg | png
    parent_frame: str = "world"
    T_parent_optical: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name or " " in self.name:
            raise WriterError(f"camera name {self.name!r} must be non-empty, without '/' or spaces")
        self.K = as_finite(self.K, f"camera {self.name!r} K", (3, 3))
        self.D = as_finite(self.D, f"camera {self.name!r} D").reshape(-1)
        if self.parent_frame not in MOUNT_FRAMES:
            raise WriterError(f"camera {self.name!r}: parent_frame must be one of {MOUNT_FRAMES}, got {self.parent_frame!r}")
        if self.parent_frame == "world":
            if self.T_world_optical is None:
                raise WriterError(f"camera {self.name!r}: a fixed camera needs T_world_optical (its extrinsics)")
            self.T_world_optical = as_finite(self.T_world_optical, f"camera {self.name!r} T_world_optical", (4, 4))
            _check_rotation(self.T_world_optical, f"camera {self.name!r}: T_world_optical")
            self.T_parent_optical = self.T_world_optical
        else:
            if self.T_parent_optical is None:
                raise WriterError(f"camera {self.name!r}: a camera mounted on {self.parent_frame!r} needs T_parent_optical")
            self.T_parent_optical = as_finite(self.T_parent_optical, f"camera {self.name!r} T_parent_optical", (4, 4))
            _check_rotation(self.T_parent_optical, f"camera {self.name!r}: T_parent_optical")
            self.T_world_optical = None
        if self.width <= 0 or self.height <= 0:
            raise WriterError(f"camera {self.name!r}: width and height must be positive, got {self.width}x{self.height}")
        if self.color_format not in ("jpeg", "png"):
            raise WriterError(f"camera {self.name!r}: color_format must be 'jpeg' or 'png', got {self.color_format!r}")

    @property
    def fixed(self) -> bool:
        return self.parent_frame == "world"

    def pose_at(self, T_world_ee: np.ndarray | None) -> np.ndarray:
        """World pose (4, 4) of the optical frame, given the gripper pose of the step (mounted cameras)."""
        if self.fixed:
            return self.T_world_optical
        if T_world_ee is None:
            raise WriterError(f"camera {self.name!r} is mounted on the gripper; its pose needs the step's ee pose")
        return T_world_ee @ self.T_parent_optical

    @property
    def P(self) -> np.ndarray:
        """(3, 4) projection matrix of the rectified image, as in CameraInfo."""
        return np.hstack([self.K, np.zeros((3, 1))])


@dataclass
class EpisodeOutcome:
    """How the episode ended: overall success, number of sub-goal steps achieved, score in [0, 1]."""

    success: bool | None = None
    steps_completed: int = 0
    steps_total: int = 0
    score: float | None = None
    failure_reason: str = ""


@dataclass
class EpisodeInfo:
    """The ``ghost.episode`` record. Everything a catalog needs to find this episode."""

    kind: str
    embodiment: str
    task: str
    instruction: str = ""
    objects: list[str] = field(default_factory=list)
    variant: str = ""
    source: str = "sim"
    fps: float = 15.0
    seed: int | None = None
    operator: str = ""
    policy: str = ""
    checkpoint: str = ""
    episode_id: str = field(default_factory=lambda: str(uuid.uuid4()))
    extra: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise WriterError(f"episode kind {self.kind!r} is not one of {', '.join(KINDS)}")
        if self.source not in SOURCES:
            raise WriterError(f"episode source {self.source!r} is not one of {', '.join(SOURCES)}")
        if not (self.fps > 0 and math.isfinite(self.fps)):
            raise WriterError(f"episode fps must be positive, got {self.fps}")
        if not self.task:
            raise WriterError("episode task must be a non-empty name, e.g. 'mug-in-bin'")
        if not self.embodiment:
            raise WriterError("episode embodiment must be non-empty, e.g. 'aloha-right' or 'human-hand'")


def encode_record(
    info: EpisodeInfo,
    outcome: EpisodeOutcome | None,
    *,
    status: str,
    num_steps: int,
    start_time_ns: int,
    end_time_ns: int,
    cameras: list[str],
    recorded_at: str,
    software_version: str,
) -> dict[str, str]:
    """Flatten the episode record to MCAP metadata (a ``str -> str`` map; JSON for lists)."""
    d = asdict(info)
    extra = d.pop("extra")
    out = {k: (json.dumps(v) if isinstance(v, list) else ("" if v is None else str(v))) for k, v in d.items()}
    out.update({f"extra.{k}": str(v) for k, v in extra.items()})
    o = outcome or EpisodeOutcome()
    out.update(
        success="" if o.success is None else str(bool(o.success)).lower(),
        steps_completed=str(o.steps_completed),
        steps_total=str(o.steps_total),
        score="" if o.score is None else repr(float(o.score)),
        failure_reason=o.failure_reason,
        status=status,
        num_steps=str(num_steps),
        start_time_ns=str(start_time_ns),
        end_time_ns=str(end_time_ns),
        cameras=json.dumps(cameras),
        recorded_at=recorded_at,
        format_version=FORMAT_VERSION,
        software_version=software_version,
    )
    return seal_record(out)


def _record_crc(meta: dict[str, str]) -> str:
    body = json.dumps(sorted((k, v) for k, v in meta.items() if k != RECORD_CRC_KEY), separators=(",", ":"))
    return f"{zlib.crc32(body.encode()):08x}"


def seal_record(meta: dict[str, str]) -> dict[str, str]:
    """``meta`` with its ``record_crc32``: call after the last change to a record."""
    out = {k: v for k, v in meta.items() if k != RECORD_CRC_KEY}
    out[RECORD_CRC_KEY] = _record_crc(out)
    return out


def verify_record(meta: dict[str, str]) -> None:
    """Raise ``ValueError`` unless the record's CRC matches its keys and values."""
    want = meta.get(RECORD_CRC_KEY)
    if want is None and meta.get("format_version") in UNSEALED_FORMAT_VERSIONS:
        return  # an older file: its chunks are still CRC-checked, its record has none to check
    if want is None:
        raise ValueError(f"it has no {RECORD_CRC_KEY} (written by a version without record checksums, or damaged)")
    if want != _record_crc(meta):
        raise ValueError("its CRC does not match its content; the record is damaged")


@dataclass
class EpisodeRecord:
    """The decoded ``ghost.episode`` record as the reader returns it."""

    info: EpisodeInfo
    outcome: EpisodeOutcome
    status: str           # complete | incomplete
    num_steps: int
    start_time_ns: int
    end_time_ns: int
    cameras: list[str]
    recorded_at: str
    format_version: str
    software_version: str

    @property
    def episode_id(self) -> str:
        return self.info.episode_id

    @property
    def duration_s(self) -> float:
        return (self.end_time_ns - self.start_time_ns) / 1e9

    def as_dict(self) -> dict[str, object]:
        d: dict[str, object] = {**asdict(self.info), **asdict(self.outcome)}
        d.update(
            status=self.status, num_steps=self.num_steps, start_time_ns=self.start_time_ns,
            end_time_ns=self.end_time_ns, cameras=self.cameras, recorded_at=self.recorded_at,
            format_version=self.format_version, software_version=self.software_version,
        )
        return d


def decode_record(meta: dict[str, str]) -> EpisodeRecord:
    """Inverse of :func:`encode_record`. Raises ``KeyError``/``ValueError`` on a malformed or damaged map."""
    verify_record(meta)
    def opt_int(s: str) -> int | None:
        return None if s == "" else int(s)

    info = EpisodeInfo(
        kind=meta["kind"], embodiment=meta["embodiment"], task=meta["task"],
        instruction=meta.get("instruction", ""), objects=json.loads(meta.get("objects", "[]")),
        variant=meta.get("variant", ""), source=meta.get("source", "sim"), fps=float(meta["fps"]),
        seed=opt_int(meta.get("seed", "")), operator=meta.get("operator", ""),
        policy=meta.get("policy", ""), checkpoint=meta.get("checkpoint", ""),
        episode_id=meta["episode_id"],
        extra={k[len("extra."):]: v for k, v in meta.items() if k.startswith("extra.")},
    )
    success = meta.get("success", "")
    score = meta.get("score", "")
    outcome = EpisodeOutcome(
        success=None if success == "" else success == "true",
        steps_completed=int(meta.get("steps_completed", "0")),
        steps_total=int(meta.get("steps_total", "0")),
        score=None if score == "" else float(score),
        failure_reason=meta.get("failure_reason", ""),
    )
    return EpisodeRecord(
        info=info, outcome=outcome, status=meta.get("status", "complete"),
        num_steps=int(meta.get("num_steps", "0")), start_time_ns=int(meta.get("start_time_ns", "0")),
        end_time_ns=int(meta.get("end_time_ns", "0")), cameras=json.loads(meta.get("cameras", "[]")),
        recorded_at=meta.get("recorded_at", ""), format_version=meta.get("format_version", ""),
        software_version=meta.get("software_version", ""),
    )


@dataclass
class SubGoal:
    """A sub-goal: keypoints ``(4, 3)`` (world, m) at ``step`` where it is reached."""

    index: int
    step: int
    label: str
    keypoints: np.ndarray
    source: str = "gripper"
    log_time_ns: int | None = None

    def __post_init__(self) -> None:
        self.keypoints = as_keypoints(self.keypoints, f"sub-goal {self.index}")
        if self.source not in SUBGOAL_SOURCES:
            raise WriterError(f"sub-goal source {self.source!r} is not one of {', '.join(SUBGOAL_SOURCES)}")
        if self.index < 0 or self.step < 0:
            raise WriterError(f"sub-goal index and step must be >= 0, got {self.index}, {self.step}")


@dataclass
class StepOutcome:
    """k-step success: whether task step ``subgoal_index`` (``label``) succeeded, decided at ``step``."""

    subgoal_index: int
    label: str
    step: int
    success: bool
    failure_reason: str = ""
    log_time_ns: int | None = None

    def __post_init__(self) -> None:
        if self.subgoal_index < 0 or self.step < 0:
            raise WriterError(f"step outcome {self.label!r}: subgoal_index and step must be >= 0, "
                              f"got {self.subgoal_index}, {self.step}")


@dataclass
class GoalPrediction:
    """A GMM goal prediction: ``weights`` (K,), ``means`` (K, 4, 3), ``sampled`` (4, 3), optional ``target`` (4, 3)."""

    step: int
    subgoal_index: int
    weights: np.ndarray
    means: np.ndarray
    sampled: np.ndarray
    target: np.ndarray | None = None
    sigma_m: float = 0.02
    nll: float = float("nan")
    policy: str = ""
    log_time_ns: int | None = None

    def __post_init__(self) -> None:
        if self.step < 0 or self.subgoal_index < 0:
            raise WriterError(f"goal prediction: step and subgoal_index must be >= 0, got {self.step}, {self.subgoal_index}")
        self.weights = as_finite(self.weights, "goal prediction weights").reshape(-1)
        # top-K of a mixture: non-negative, and at most the whole mixture's mass
        if len(self.weights) == 0 or np.any(self.weights < 0) or self.weights.sum() > 1 + 1e-4:
            raise WriterError(
                f"goal prediction at step {self.step}: weights must be K >= 1 non-negative mixture weights "
                f"summing to at most 1, got {np.round(self.weights, 4).tolist()}"
            )
        self.means = as_finite(self.means, "goal prediction means")
        if self.means.shape != (len(self.weights), NUM_KEYPOINTS, 3):
            raise WriterError(
                f"goal prediction means: expected shape ({len(self.weights)}, 4, 3), got {self.means.shape}"
            )
        self.sampled = as_keypoints(self.sampled, "goal prediction sampled")
        if self.target is not None:
            self.target = as_keypoints(self.target, "goal prediction target")


@dataclass
class JointState:
    names: list[str]
    position: np.ndarray
    velocity: np.ndarray | None = None
    effort: np.ndarray | None = None


@dataclass
class Step:
    """Everything logged at one step, aligned to the step clock. Missing topics are ``None``/empty.

    ``color[cam]`` (H, W, 3) uint8 RGB; ``depth_mm[cam]`` (H, W) uint16; ``keypoints`` (4, 3) m;
    ``action`` (10,) = position (3), 6D rotation (6), gripper opening m (1).
    """

    index: int
    log_time_ns: int
    color: dict[str, np.ndarray] = field(default_factory=dict)
    depth_mm: dict[str, np.ndarray] = field(default_factory=dict)
    keypoints: np.ndarray | None = None
    keypoint_confidence: np.ndarray | None = None
    keypoint_source: str = ""
    gripper_opening_m: float | None = None
    gripper_closed: bool | None = None
    joints: JointState | None = None
    action: np.ndarray | None = None
    expert_action: np.ndarray | None = None  # (10,) /action/expert: the label, when it differs from the executed one
    intervention: bool | None = None         # /intervention: a human had taken over at this step
    ee_pose: np.ndarray | None = None  # (4, 4) T_world_ee from /tf, when logged
    camera_poses: dict[str, np.ndarray] = field(default_factory=dict)  # (4, 4) T_world_optical per camera
    goal_predictions: list[GoalPrediction] = field(default_factory=list)
    events: list[StepOutcome] = field(default_factory=list)
