"""``ghost ingest aloha-hdf5``: ALOHA / ACT episode files -> platform episodes.

ACT's layout (one episode per file)::

    /observations/qpos               (T, 14)  left arm 6 joints + gripper, right arm 6 joints + gripper
    /observations/qvel, /effort      (T, 14)  optional
    /observations/images/<cam>       (T, H, W, 3) uint8, or (T, N) JPEG bytes when attrs['compress']
    /observations/images_depth/<cam> (T, H, W) uint16 mm or float m, optional
    /observations/ee_pose            end-effector pose of the active arm, needed for keypoints (see below)
    /action                          (T, 14) joint-space targets (ACT's action)

Keypoints are the platform's core supervision, and ACT files carry joint angles only. Computing
them needs the arm's forward kinematics *and* where the arm's base stands in the calibrated world
frame — neither is in the file. So the importer takes, in order: a Python ``fk`` callable
(``qpos (14,) -> T_world_ee (4, 4)``, e.g. from a MuJoCo model of the same robot), or an
end-effector pose dataset (``/observations/ee_pose`` by default: (T, 4, 4), (T, 7) xyz + quaternion
xyzw, or the same per arm as (T, 2, 4, 4) / (T, 14)), and otherwise refuses the file, saying so.
The 10-D action is the next step's end-effector pose and opening (ACT's joint targets are not
end-effector actions; they stay in the source file).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PositiveFloat, ValidationError
from tqdm import tqdm

from ghost_logs.errors import IngestError
from ghost_logs.ingest.common import (
    GripperKeypointModel,
    OutputBatch,
    action_from_pose,
    camera_spec_from_dict,
    check_keys,
    depth_m_to_mm,
    episode_id_for,
    gripper_subgoals,
    load_calibration,
    load_structured,
    nearest_previous,
    pose_matrix,
    require_mapping,
    safe_name,
    source_fingerprint,
    step_times,
    to_rgb8,
)
from ghost_logs.ingest.mapping import GripperGeometryMapping, Transform
from ghost_logs.log.records import CameraSpec, EpisodeInfo, EpisodeOutcome, JointState
from ghost_logs.metadata import OUTCOME_KEYS, parse_outcome, validation_message
from ghost_logs.robots.fk import ARM_MODELS, VX300S_JOINTS

ALOHA_ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")
ALOHA_JOINT_NAMES = tuple(f"{side}_{j}" for side in ("left", "right") for j in ALOHA_ARM_JOINTS)
GRIPPER_INDEX = {"left": 6, "right": 13}
ARM_INDEX = {"left": 0, "right": 1}

FK = Callable[[np.ndarray], np.ndarray]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class AlohaSettings(BaseModel):
    """The ``aloha:`` section of the calibration file (all optional)."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)

    arm: Literal["left", "right"] = "right"  # the active arm: its gripper and pose are the end-effector
    source_fps: PositiveFloat = 50.0     # ALOHA records at 50 Hz
    ee_pose: str = "/observations/ee_pose"
    T_world_pose: Transform = Field(default_factory=lambda: np.eye(4))  # pose dataset frame -> world
    fk: Literal[ARM_MODELS] | None = None  # type: ignore[valid-type]  # qpos -> gripper pose by the arm model
    T_world_base: Transform = Field(default_factory=lambda: np.eye(4))  # the arm's base in the world (fk)
    gripper_normalized: bool = True      # ACT stores gripper position normalised to [0, 1], 1 = open
    gripper_open_m: Finite = 0.08        # opening at normalised 1 (or scale for raw values)
    gripper_closed_m: Finite = 0.0       # opening at normalised 0
    closed_below_m: Finite = 0.04
    color_order: Literal["rgb", "bgr"] = "rgb"  # channel order of the stored frames
    gripper_geometry: GripperGeometryMapping = Field(default_factory=GripperGeometryMapping)

    @property
    def gripper(self) -> GripperKeypointModel:
        return self.gripper_geometry.model()

    def opening_m(self, g: np.ndarray) -> np.ndarray:
        """Gripper opening (m) from the recorded gripper position (normalised or raw)."""
        return (self.gripper_closed_m + g * (self.gripper_open_m - self.gripper_closed_m)) if self.gripper_normalized \
            else g * self.gripper_open_m


def _settings(d: dict[str, Any], where: str) -> AlohaSettings:
    try:
        return AlohaSettings.model_validate(d)
    except ValidationError as exc:
        raise IngestError(validation_message(exc, where)) from None


@dataclass
class _Source:
    path: Path
    T: int
    qpos: np.ndarray                    # (T, 14)
    qvel: np.ndarray | None
    effort: np.ndarray | None
    action: np.ndarray | None           # (T, 14) ACT joint targets; its gripper column is the operator's command
    T_world_pose: np.ndarray            # (T, 4, 4) recorded pose of the active arm, in world
    cameras: list[CameraSpec]
    image_keys: dict[str, str]          # camera -> dataset
    depth_keys: dict[str, str]
    compressed: bool
    outcome: EpisodeOutcome             # from the file's attributes; unknown (success None) if none


def _poses_from_dataset(arr: np.ndarray, arm: str, where: str) -> np.ndarray:
    """(T, 4, 4) from (T, 4, 4), (T, 7), (T, 2, 4, 4) or (T, 14) (xyz + quaternion xyzw per arm)."""
    a = ARM_INDEX[arm]
    if arr.ndim == 3 and arr.shape[1:] == (4, 4):
        return arr.astype(np.float64)
    if arr.ndim == 4 and arr.shape[1:] == (2, 4, 4):
        return arr[:, a].astype(np.float64)
    if arr.ndim == 2 and arr.shape[1] in (7, 14):
        v = arr[:, 7 * a: 7 * a + 7] if arr.shape[1] == 14 else arr
        return np.stack([pose_matrix(r[:3], r[3:7]) for r in v.astype(np.float64)])
    raise IngestError(f"{where}: end-effector pose dataset has shape {arr.shape}; expected (T, 4, 4), (T, 7) "
                      "xyz + quaternion xyzw, or per arm (T, 2, 4, 4) / (T, 14)")


def _poses(f: Any, qpos: np.ndarray, s: AlohaSettings, fk: FK | None, where: str) -> np.ndarray:
    """(T, 4, 4) T_world_ee of the active arm: a Python ``fk``, the arm model (``aloha.fk``), or a pose dataset."""
    T = len(qpos)
    if fk is not None:
        poses = np.stack([np.asarray(fk(q), dtype=np.float64) for q in qpos])
        if poses.shape != (T, 4, 4):
            raise IngestError(f"{where}: fk returned shape {poses.shape[1:]} per step; expected (4, 4)")
        return poses
    if s.fk:
        from ghost_logs.robots import arm_fk

        a = 7 * ARM_INDEX[s.arm]  # ACT's qpos per arm: the six joints, then the gripper
        return arm_fk(s.fk, s.T_world_base)(qpos[:, a: a + len(VX300S_JOINTS)])
    if s.ee_pose.lstrip("/") in f:
        poses = s.T_world_pose @ _poses_from_dataset(np.asarray(f[s.ee_pose.lstrip("/")]), s.arm, f"{where}: {s.ee_pose}")
        if len(poses) != T:
            raise IngestError(f"{where}: {s.ee_pose} has {len(poses)} poses, qpos has {T} steps")
        return poses
    raise IngestError(
        f"{where}: no end-effector pose ({s.ee_pose} is missing). ACT files hold joint angles only, and "
        "keypoints need the gripper pose in the calibrated world frame. Give the arm model in the calibration "
        "file (aloha: {fk: vx300s, T_world_base: {translation: [...], quaternion_xyzw: [...]}}), or an "
        "end-effector pose dataset ((T, 4, 4) or (T, 7) xyz + quaternion xyzw, named with aloha.ee_pose / "
        "--ee-pose-dataset)"
    )


def _file_outcome(f: Any, where: str) -> EpisodeOutcome:
    """The outcome an HDF5 file's root attributes state (``success``, ``score``, ...), if any."""
    attrs = {k: f.attrs[k] for k in OUTCOME_KEYS if k in f.attrs}
    attrs = {k: v.item() if hasattr(v, "item") else (v.decode() if isinstance(v, bytes) else v) for k, v in attrs.items()}
    return parse_outcome(attrs, f"{where}: attributes", IngestError)


def _inspect(path: Path, calib: dict[str, dict[str, Any]], s: AlohaSettings, cameras_wanted: Sequence[str] | None,
             fk: FK | None) -> _Source:
    """Open and check one file completely (shapes, calibration, pose) before anything is written."""
    import h5py

    where = f"HDF5 {path}"
    if not path.is_file():
        raise IngestError(f"{where}: file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise IngestError(f"{where}: not a readable HDF5 file ({exc})") from None
    with f:
        if "observations/qpos" not in f:
            raise IngestError(f"{where}: no /observations/qpos; not an ALOHA/ACT episode file")
        qpos = np.asarray(f["observations/qpos"], dtype=np.float64)
        if qpos.ndim != 2 or qpos.shape[1] != 14 or len(qpos) == 0:
            raise IngestError(f"{where}: /observations/qpos has shape {qpos.shape}; expected (T, 14) for bimanual ALOHA")
        T = len(qpos)

        def optional(key: str) -> np.ndarray | None:
            if key not in f:
                return None
            a = np.asarray(f[key], dtype=np.float64)
            if a.shape != qpos.shape:
                raise IngestError(f"{where}: /{key} has shape {a.shape}, /observations/qpos {qpos.shape}")
            return a

        qvel, effort, action = optional("observations/qvel"), optional("observations/effort"), optional("action")
        images = f.get("observations/images")
        if not isinstance(images, h5py.Group) or len(images) == 0:
            raise IngestError(f"{where}: no camera images (/observations/images/<cam> is missing or empty); "
                              "the platform's episodes need at least one calibrated camera")
        names = list(cameras_wanted) if cameras_wanted else sorted(images)
        absent = [c for c in names if c not in images]
        if absent:
            raise IngestError(f"{where}: camera(s) {absent} not in /observations/images (it has {sorted(images)})")
        compressed = bool(f.attrs.get("compress", False))
        depth_group = f.get("observations/images_depth")
        cams, image_keys, depth_keys = [], {}, {}
        for c in names:
            if c not in calib:
                raise IngestError(f"{where}: camera {c!r} has no calibration in the calibration file "
                                  f"(calibrated: {sorted(calib) or 'none'}); add it, or pick cameras with --camera")
            ds = images[c]
            has_depth = isinstance(depth_group, h5py.Group) and c in depth_group
            spec = camera_spec_from_dict(c, {"color_format": "jpeg" if compressed else "png", **calib[c],
                                             "has_depth": has_depth}, f"calibration for {path.name}")
            if len(ds) != T:
                raise IngestError(f"{where}: /observations/images/{c} has {len(ds)} frames, qpos has {T}")
            if not compressed and ds.shape[1:] != (spec.height, spec.width, 3):
                raise IngestError(f"{where}: /observations/images/{c} frames are {ds.shape[1:]}; the calibration says "
                                  f"({spec.height}, {spec.width}, 3)")
            if has_depth:
                dd = depth_group[c]
                if dd.shape != (T, spec.height, spec.width):
                    raise IngestError(f"{where}: /observations/images_depth/{c} has shape {dd.shape}; expected "
                                      f"({T}, {spec.height}, {spec.width}) registered to colour")
                depth_keys[c] = f"observations/images_depth/{c}"
            cams.append(spec)
            image_keys[c] = f"observations/images/{c}"

        poses = _poses(f, qpos, s, fk, where)
        if not np.all(np.isfinite(poses)):
            raise IngestError(f"{where}: the end-effector poses contain NaN or inf")
        outcome = _file_outcome(f, where)
    return _Source(path, T, qpos, qvel, effort, action, poses, cams, image_keys, depth_keys, compressed, outcome)


def _frame(ds: Any, i: int, compressed: bool, order: str, what: str) -> np.ndarray:
    if compressed:
        img = cv2.imdecode(np.asarray(ds[i], dtype=np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise IngestError(f"{what}: frame {i} is not a decodable JPEG/PNG")
        return to_rgb8(img, order, what)  # cv2 round-trips the channel order it was given
    return to_rgb8(np.asarray(ds[i]), order, what)


def _write(src: _Source, s: AlohaSettings, info: EpisodeInfo, fps: float, path: Path, start_ns: int,
           progress: bool) -> None:
    import h5py

    from ghost_logs.log.writer import EpisodeWriter

    times = step_times(0, round((src.T - 1) * 1e9 / s.source_fps), fps)
    src_times = np.round(np.arange(src.T) * 1e9 / s.source_fps).astype(np.int64)
    idx = nearest_previous(src_times, times)
    to_m = s.opening_m

    opening = to_m(src.qpos[:, GRIPPER_INDEX[s.arm]])
    kps, ees = zip(*(s.gripper.keypoints(src.T_world_pose[i], float(opening[i])) for i in idx), strict=True)
    keypoints, ee = np.stack(kps), np.stack(ees)
    op = opening[idx]
    closed = op < s.closed_below_m
    n = len(idx)
    # sub-goals from the leader's gripper command when the file has it: the follower's measured gap
    # stops at the object's width on a grasp
    signal = op if src.action is None else to_m(src.action[:, GRIPPER_INDEX[s.arm]])[idx]
    subgoals = gripper_subgoals(signal, keypoints, s.closed_below_m, where=f"HDF5 {src.path}")
    with h5py.File(src.path, "r") as f, EpisodeWriter(path, info, cameras=src.cameras, start_time_ns=start_ns) as w:
        for k in tqdm(range(n), desc=f"write {src.path.stem}", unit="step", disable=None if progress else True,
                      leave=False):
            i = int(idx[k])
            color = {c: _frame(f[key], i, src.compressed, s.color_order, f"HDF5 {src.path}: /{key}")
                     for c, key in src.image_keys.items()}
            depth = {}
            for c, key in src.depth_keys.items():
                d = np.asarray(f[key][i])
                depth[c] = d.astype(np.uint16) if d.dtype == np.uint16 else depth_m_to_mm(d)
            joints = JointState(list(ALOHA_JOINT_NAMES), src.qpos[i],
                                None if src.qvel is None else src.qvel[i], None if src.effort is None else src.effort[i])
            nxt = min(k + 1, n - 1)
            w.write_step(keypoints=keypoints[k], keypoint_source="fk", gripper_opening_m=float(op[k]),
                         gripper_closed=bool(closed[k]), color=color, depth_mm=depth, joints=joints,
                         action=action_from_pose(ee[nxt], float(op[nxt])), ee_pose=ee[k],
                         log_time_ns=start_ns + int(times[k]))
        for sg in subgoals:
            w.write_subgoal(sg)
        w.finish(src.outcome)


def ingest_aloha_hdf5(
    files: Sequence[str | Path],
    calibration: str | Path,
    task: str,
    workspace: str | Path,
    *,
    instruction: str = "",
    fps: float = 15.0,
    source_fps: float | None = None,
    ee_pose_dataset: str | None = None,
    cameras: Sequence[str] | None = None,
    embodiment: str | None = None,
    operator: str = "",
    name: str | None = None,
    overwrite: bool = False,
    progress: bool = True,
    fk: FK | None = None,
) -> list[Path]:
    """Import ALOHA/ACT HDF5 episodes (one per file) into ``<workspace>/episodes/<file stem>.mcap``.

    ACT names every file ``episode_N.hdf5``, so two datasets collide: ``name`` names the episode
    of a single file, or prefixes ``<name>_<file stem>`` for several. An existing file of that name
    is refused (nothing written) unless ``overwrite``. Every file is checked before the first is
    written; one bad file writes nothing.
    """
    if not files:
        raise IngestError("no HDF5 files given")
    if not task:
        raise IngestError("a task name is required (--task mug-in-bin)")
    if not (fps > 0):
        raise IngestError(f"--fps must be positive, got {fps}")
    calib_path = Path(calibration)
    calib = load_calibration(calib_path)
    top = require_mapping(load_structured(calib_path, "calibration"), f"calibration {calib_path}")
    check_keys(top, {"cameras", "aloha"}, f"calibration {calib_path}")
    s = _settings(require_mapping(top.get("aloha"), f"calibration {calib_path}: aloha"),
                  f"calibration {calib_path}: aloha")
    if source_fps is not None:
        s.source_fps = float(source_fps)
    if ee_pose_dataset:
        s.ee_pose = ee_pose_dataset
    paths = [Path(p) for p in files]
    sources = [_inspect(p, calib, s, cameras, fk) for p in paths]
    names = [safe_name(p.stem if not name else name if len(paths) == 1 else f"{name}_{p.stem}") for p in paths]
    batch = OutputBatch.for_workspace(workspace, overwrite=overwrite)
    batch.check_free(names)
    with batch:
        for src, name in zip(sources, names, strict=True):
            info = EpisodeInfo(
                kind="teleop", embodiment=embodiment or f"aloha-{s.arm}", task=task, instruction=instruction,
                source="real", fps=fps, operator=operator,
                episode_id=episode_id_for("aloha-hdf5", source_fingerprint(src.path), fps),
                extra={"ingested_from": str(src.path), "ingest_format": "aloha-hdf5",
                       "ingest_calibration": str(calib_path), "source_fps": repr(s.source_fps),
                       "keypoints_from": "fk callable" if fk else f"fk {s.fk}" if s.fk else s.ee_pose,
                       "subgoals": "gripper"},
            )
            # ACT files carry no capture time; the file's modification time is the best anchor left.
            start_ns = src.path.stat().st_mtime_ns
            _write(src, s, info, fps, batch.reserve(name), start_ns, progress)
    return list(batch.written)
