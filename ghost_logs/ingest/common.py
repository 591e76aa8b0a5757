"""Pieces every importer shares: calibration parsing, the step clock, pixel conversion, keypoints
from a gripper pose, and all-or-nothing output.

Importers validate their whole input before the first byte is written; whatever still fails
while writing (a corrupt frame, a full disk) is cleaned up by :class:`OutputBatch`, so a failed
``ghost ingest`` leaves no ``.mcap`` behind.
"""

from __future__ import annotations

import json
import os
import re
import uuid
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from ghost_logs import storage
from ghost_logs.errors import GhostError, IngestError, LogFormatError
from ghost_logs.geometry import matrix_from_quat_xyzw
from ghost_logs.log.reader import EpisodeReader
from ghost_logs.log.records import MOUNT_FRAMES, CameraSpec, SubGoal
from ghost_logs.subgoals import extract_subgoals
from ghost_logs.workspace import Workspace

# Namespace of the deterministic episode ids of imported episodes (uuid5 over source and segment),
# so importing the same bag twice gives the same ids and the catalog sees a duplicate, not a twin.
INGEST_NAMESPACE = uuid.UUID("5b0c2a47-3c51-4f0e-9a53-6f1a4b1b2c7e")


def episode_id_for(*parts: object) -> str:
    return str(uuid.uuid5(INGEST_NAMESPACE, "\x1f".join(str(p) for p in parts)))


def source_fingerprint(path: Path) -> str:
    """Name and size of a source file or folder: stable across machines, cheap to compute."""
    if path.is_dir():
        size = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    else:
        size = path.stat().st_size
    return f"{path.name}:{size}"


# --------------------------------------------------------------------------- structured files
def load_structured(path: Path, what: str) -> Any:
    """Parse a YAML or JSON file (JSON is YAML, but a .json gets JSON's clearer error messages)."""
    if not path.is_file():
        raise IngestError(f"{what} {path}: file not found")
    text = path.read_text(encoding="utf-8")
    try:
        return json.loads(text) if path.suffix.lower() == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise IngestError(f"{what} {path}: not valid {'JSON' if path.suffix == '.json' else 'YAML'}: {exc}") from None


def require_mapping(value: object, what: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise IngestError(f"{what}: expected a mapping (key: value), got {type(value).__name__}")
    return dict(value)


def check_keys(d: Mapping[str, Any], allowed: set[str], what: str) -> None:
    """Refuse unknown keys: a typo in a mapping must not silently drop a stream."""
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise IngestError(f"{what}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


def as_array(value: object, shape: tuple[int, ...], what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise IngestError(f"{what}: expected numbers of shape {shape}, got {value!r}") from None
    if arr.size == int(np.prod(shape)) and arr.shape != shape:
        arr = arr.reshape(shape)  # K given flat as 9 numbers, row-major, as in CameraInfo
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise IngestError(f"{what}: expected finite numbers of shape {shape}, got shape {arr.shape}")
    return arr


# --------------------------------------------------------------------------- rotations, poses
def pose_matrix(position_m: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = matrix_from_quat_xyzw(quat_xyzw)
    T[:3, 3] = position_m
    return T


def parse_transform(value: object, what: str) -> np.ndarray:
    """A rigid transform (4, 4) from a 4x4 nested list or ``{translation: [3], quaternion_xyzw: [4]}``."""
    if isinstance(value, Mapping):
        check_keys(value, {"translation", "quaternion_xyzw"}, what)
        if "translation" not in value or "quaternion_xyzw" not in value:
            raise IngestError(f"{what}: give both 'translation' [x, y, z] (m) and 'quaternion_xyzw' [x, y, z, w]")
        t = as_array(value["translation"], (3,), f"{what} translation")
        q = as_array(value["quaternion_xyzw"], (4,), f"{what} quaternion_xyzw")
        if np.linalg.norm(q) < 1e-9:
            raise IngestError(f"{what}: quaternion is zero")
        return pose_matrix(t, q)
    T = as_array(value, (4, 4), what)
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or not np.isclose(np.linalg.det(R), 1.0, atol=1e-5):
        raise IngestError(f"{what}: rotation part is not orthonormal with det +1")
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise IngestError(f"{what}: last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    return T


def action_from_pose(T_world_ee: np.ndarray, opening_m: float) -> np.ndarray:
    """10-D absolute end-effector action: position (3), 6D rotation (6), gripper opening m (1)."""
    from ghost_logs.geometry import rotation_6d_from_matrix

    return np.concatenate([T_world_ee[:3, 3], rotation_6d_from_matrix(T_world_ee[:3, :3]), [opening_m]])


# --------------------------------------------------------------------------- calibration
CAMERA_KEYS = {"K", "D", "width", "height", "T_world_optical", "color_format", "has_depth", "parent_frame",
               "T_parent_optical"}


def camera_spec_from_dict(name: str, d: Mapping[str, Any], where: str, **defaults: Any) -> CameraSpec:
    """A :class:`CameraSpec` from ``{K, D, width, height, T_world_optical}`` (YAML/JSON).

    ``defaults`` fills what ``d`` leaves out (e.g. intrinsics from a bag's CameraInfo); whatever is
    still missing is refused by name, because an uncalibrated camera makes an invalid log.
    """
    what = f"{where}: camera {name!r}"
    check_keys(d, CAMERA_KEYS, what)
    merged = {**defaults, **{k: v for k, v in d.items() if v is not None}}
    # A wrist camera moves with the gripper: it is calibrated by its mount on `ee`, not a world pose.
    parent = str(merged.get("parent_frame", "world"))
    if parent not in MOUNT_FRAMES:
        raise IngestError(f"{what}: parent_frame {parent!r} is not one of {', '.join(MOUNT_FRAMES)}")
    extrinsics = "T_world_optical" if parent == "world" else "T_parent_optical"
    missing = [k for k in ("K", "width", "height", extrinsics) if k not in merged]
    if missing:
        raise IngestError(
            f"{what} has no calibration ({', '.join(missing)} missing); give K (3x3), D, width, height and "
            "T_world_optical (4x4, optical frame -> world) — or, for a wrist camera, parent_frame: ee and "
            "T_parent_optical (4x4, optical frame -> gripper) — in the calibration, or record camera_info and /tf_static"
        )
    try:
        width, height = int(merged["width"]), int(merged["height"])
    except (TypeError, ValueError):
        raise IngestError(f"{what}: width and height must be integers") from None
    D = np.asarray(merged.get("D", np.zeros(5)), dtype=np.float64).reshape(-1)
    try:
        return CameraSpec(
            name=name, K=as_array(merged["K"], (3, 3), f"{what} K"), width=width, height=height,
            T_world_optical=parse_transform(merged["T_world_optical"], f"{what} T_world_optical") if parent == "world" else None,
            parent_frame=parent,
            T_parent_optical=parse_transform(merged["T_parent_optical"], f"{what} T_parent_optical") if parent == "ee" else None,
            D=D, has_depth=bool(merged.get("has_depth", True)), color_format=str(merged.get("color_format", "jpeg")),
        )
    except GhostError as exc:
        if isinstance(exc, IngestError):
            raise
        raise IngestError(f"{what}: {exc}") from None


def load_calibration(path: Path) -> dict[str, dict[str, Any]]:
    """``{camera name: raw calibration dict}`` from a file with a top-level ``cameras:`` mapping."""
    data = require_mapping(load_structured(path, "calibration"), f"calibration {path}")
    cams = require_mapping(data.get("cameras"), f"calibration {path}: 'cameras'")
    if not cams:
        raise IngestError(f"calibration {path}: no 'cameras' given; expected cameras: {{name: {{K, D, width, height, T_world_optical}}}}")
    return {str(k): require_mapping(v, f"calibration {path}: camera {k!r}") for k, v in cams.items()}


# --------------------------------------------------------------------------- step clock
def step_times(start_ns: int, end_ns: int, fps: float) -> np.ndarray:
    """Fixed step clock ``start + round(k * 1e9 / fps)`` for every step not after ``end_ns`` (int64 ns)."""
    if end_ns < start_ns:
        return np.zeros(0, dtype=np.int64)
    period = 1e9 / fps
    # +0.5 ns: an end that is itself a rounded step time (e.g. the last frame of a 30 Hz video) is kept
    n = int(np.floor((end_ns - start_ns + 0.5) / period)) + 1
    times = start_ns + np.round(np.arange(n) * period).astype(np.int64)
    return times[times <= end_ns]


def nearest_previous(src_times_ns: np.ndarray, query_ns: np.ndarray) -> np.ndarray:
    """For each query time, the index of the latest source sample at or before it (-1 if none).

    ``src_times_ns`` need not be sorted (header stamps can arrive out of order); ties keep the
    later-arriving sample, as a live subscriber would have seen it last.
    """
    src = np.asarray(src_times_ns, dtype=np.int64)
    order = np.argsort(src, kind="stable")
    pos = np.searchsorted(src[order], np.asarray(query_ns, dtype=np.int64), side="right") - 1
    return np.where(pos >= 0, order[np.clip(pos, 0, None)], -1)


# --------------------------------------------------------------------------- pixels
def to_rgb8(img: np.ndarray, channel_order: str, what: str) -> np.ndarray:
    """(H, W), (H, W, 3) or (H, W, 4) uint8 in ``rgb``/``bgr`` order -> (H, W, 3) uint8 RGB."""
    if img.dtype != np.uint8:
        raise IngestError(f"{what}: colour images must be 8-bit, got {img.dtype}")
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise IngestError(f"{what}: expected an (H, W, 3) colour image, got shape {img.shape}")
    img = img[:, :, :3]
    return np.ascontiguousarray(img[:, :, ::-1] if channel_order == "bgr" else img)


def depth_m_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """float metres -> uint16 millimetres, rounded; NaN/inf/<=0 (no return) become 0, far values clip."""
    d = np.asarray(depth_m, dtype=np.float64) * 1000.0
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0)
    return np.clip(np.rint(d), 0, 65535).astype(np.uint16)


def read_image_file(path: Path, what: str, *, depth: bool) -> np.ndarray:
    """A colour frame (H, W, 3) uint8 RGB, or a depth frame (H, W) uint16 mm, from an image file."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise IngestError(f"{what} {path}: not a readable image")
    if depth:
        if img.dtype != np.uint16 or img.ndim != 2:
            raise IngestError(
                f"{what} {path}: depth frames must be single-channel 16-bit PNG in millimetres, got {img.dtype} {img.shape}"
            )
        return img
    return to_rgb8(img, "bgr", f"{what} {path}")


# --------------------------------------------------------------------------- gripper keypoints
@dataclass(frozen=True)
class GripperKeypointModel:
    """How 4 keypoints follow from an end-effector pose and opening.

    ``T_pose_ee`` (4, 4) maps the platform's gripper frame ``ee`` (origin at the gripper base, x
    along the approach, y from right to left fingertip; see ``ghost_logs.geometry``) into the frame
    of the recorded pose, for bags whose pose is e.g. the flange or a tool link rather than ``ee``.
    Lengths default to the ALOHA ViperX gripper (``geometry.GripperGeometry``).
    """

    finger_length_m: float | None = None
    grasp_center_back_m: float | None = None
    T_pose_ee: np.ndarray = field(default_factory=lambda: np.eye(4))

    def keypoints(self, T_world_pose: np.ndarray, opening_m: float) -> tuple[np.ndarray, np.ndarray]:
        """-> (keypoints (4, 3) world m, T_world_ee (4, 4))."""
        from ghost_logs.geometry import GripperGeometry, keypoints_from_gripper_pose

        given = {k: v for k, v in (("finger_length_m", self.finger_length_m),
                                   ("grasp_center_back_m", self.grasp_center_back_m)) if v is not None}
        T_world_ee = T_world_pose @ self.T_pose_ee
        return keypoints_from_gripper_pose(T_world_ee, opening_m, GripperGeometry(**given)), T_world_ee


# --------------------------------------------------------------------------- sub-goals
SUBGOAL_HYSTERESIS_M = 0.005  # re-open threshold above the close threshold, so jitter is not a transition


def gripper_subgoals(
    opening_m: np.ndarray, keypoints: np.ndarray, close_below_m: float, open_above_m: float | None = None,
    where: str = "",
) -> list[SubGoal]:
    """Sub-goals at gripper close/open transitions of ``opening_m`` (T,) m, keypoints (T, 4, 3) world.

    The importers' one call site of ``ghost_logs.subgoals.extract_subgoals``, the rule sim data is
    cut by too. Called before the writer opens, so a refusal leaves nothing behind.
    """
    try:
        return list(extract_subgoals(
            np.asarray(opening_m, dtype=np.float64), np.asarray(keypoints, dtype=np.float64),
            close_below_m=close_below_m,
            open_above_m=close_below_m + SUBGOAL_HYSTERESIS_M if open_above_m is None else open_above_m,
        ))
    except GhostError as exc:
        raise IngestError(f"{where}: sub-goal extraction failed: {exc}") from None


# --------------------------------------------------------------------------- output
_SAFE_NAME = re.compile(r"[^A-Za-z0-9._-]+")


def safe_name(name: str) -> str:
    """A file-name-safe episode name (no separators, no leading dots)."""
    return _SAFE_NAME.sub("_", name).strip("._") or "episode"


class OutputBatch:
    """All-or-nothing output of one import: every episode is written to a hidden temporary name in
    the destination folder and moved to ``<name>.mcap`` with ``os.replace`` only once all of them
    are complete; on any failure every temporary file is removed.

    The temporary names do not end in ``.mcap``, so an indexer scanning the folder meanwhile never
    sees a half-written episode.

    A remote workspace (``remote``: its ``episodes/`` URL): the episodes are written so in its
    local cache folder, then each is uploaded (:func:`ghost_logs.storage.publish`, whole or not at
    all) and its local copy dropped; ``written`` then holds URLs. A name is taken when the bucket
    holds it. The check for a recording imported twice under two names reads the local folder
    only; remotely ``ghost index`` reports such a pair as a duplicate.
    """

    def __init__(self, out_dir: Path, *, overwrite: bool = False, remote: str | None = None) -> None:
        self.out_dir = Path(out_dir)
        self.overwrite = overwrite
        self.remote = remote
        self._pending: list[tuple[Path, Path]] = []
        self.written: list[Path | str] = []

    @classmethod
    def for_workspace(cls, workspace: str | os.PathLike[str] | Workspace, *, overwrite: bool = False) -> OutputBatch:
        ws = Workspace.of(workspace)
        return cls(ws.episodes_dir, overwrite=overwrite, remote=str(ws.episodes_location) if ws.remote else None)

    def _url(self, final: Path) -> str:
        return str(storage.join(self.remote or "", final.relative_to(self.out_dir).as_posix()))

    def _taken(self, final: Path) -> str | None:
        """What holds ``final``'s name already (a line for the error), or None when it is free."""
        if self.remote is None:
            return f"{final} already exists" if final.exists() else None
        if storage.stat(self._url(final)) is not None:
            return f"{self._url(final)} already exists"
        if final.exists():  # committed locally, then its upload failed: the bucket never got it
            return (f"{final} is left in the local cache by an earlier import whose upload failed "
                    f"({self._url(final)} does not exist); delete it and import again")
        return None

    def _refuse_taken(self, final: Path) -> None:
        taken = self._taken(final)
        if taken and not self.overwrite:
            raise IngestError(f"{taken}; pass --overwrite to replace it, or choose another --name")

    def _upload(self) -> None:
        """Each committed episode to the bucket, then its local copy dropped."""
        for i, (_, final) in enumerate(self._pending):
            try:
                storage.publish(final, self._url(final))
            except storage.StorageError as exc:
                rest = ", ".join(str(f) for _, f in self._pending[i + 1:])
                raise storage.StorageError(f"{exc}; uploaded before it: {len(self.written)}"
                                           + (f"; not uploaded yet, kept locally: {rest}" if rest else "")) from None
            final.unlink()
            self.written.append(self._url(final))

    def reserve(self, name: str) -> Path:
        """Temporary path to write episode ``name`` to; refuses names already taken."""
        final = self.out_dir / f"{safe_name(name)}.mcap"
        if any(f == final for _, f in self._pending):
            raise IngestError(f"two episodes of this import would both be written to {final}; give them distinct names")
        self._refuse_taken(final)
        tmp = self.out_dir / f".{final.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.partial"
        self._pending.append((tmp, final))
        return tmp

    def check_free(self, names: list[str]) -> None:
        """Refuse up front (before any work) if an output name is taken."""
        for name in names:
            final = self.out_dir / f"{safe_name(name)}.mcap"
            self._refuse_taken(final)
        dupes = {n for n in names if names.count(n) > 1}
        if dupes:
            raise IngestError(f"several episodes of this import are named {sorted(dupes)}; give them distinct names")

    def _refuse_duplicates(self) -> None:
        """Refuse episodes whose id (deterministic per source) another file of the folder already holds:
        the same recording imported twice under two names, which the catalog would index only once."""
        def episode_id(path: Path) -> str | None:
            try:
                with EpisodeReader(path) as r:
                    return r.record.info.episode_id
            except LogFormatError:  # a damaged neighbour is `ghost logs check`'s business, not the import's
                return None

        new = {episode_id(tmp): final for tmp, final in self._pending}
        replaced = {final for _, final in self._pending}
        for other in sorted(self.out_dir.rglob("*.mcap")):
            if other in replaced:
                continue
            eid = episode_id(other)
            if eid in new:
                raise IngestError(
                    f"{new[eid].name}: this recording is already imported as {other} (episode id {eid}); "
                    f"reuse its name (--name {other.stem} --overwrite) to replace it, or remove it first "
                    f"(`ghost episodes rm {other}`)")

    def __enter__(self) -> OutputBatch:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            for tmp, final in self._pending:
                if not tmp.exists():  # pragma: no cover - an importer reserved a name and wrote nothing
                    raise IngestError(f"internal: {final.name} was reserved but never written")
            try:
                self._refuse_duplicates()
            except IngestError:
                for tmp, _ in self._pending:
                    tmp.unlink(missing_ok=True)
                raise
            for tmp, final in self._pending:
                os.replace(tmp, final)
                if self.remote is None:
                    self.written.append(final)
            if self.remote is not None:
                self._upload()
        else:
            for tmp, _ in self._pending:
                tmp.unlink(missing_ok=True)

    def __iter__(self) -> Iterator[Path | str]:
        return iter(self.written)
