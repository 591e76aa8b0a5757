"""The one observation preprocessing of every policy: frames -> resized arrays, patch-centre world
points, goal heatmaps. The datasets call it on cached episode frames and the rollout runner calls
:func:`preprocess_observation` on live observations, so training and deployment see the same input.

Geometry (unprojection, projection, heatmaps, intrinsics scaling, 6D rotations) comes from
``ghost_logs.geometry`` only.
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from ghost_logs import geometry as geo
from ghost_logs.errors import TrainingError
from training.configbase import ConfigBase


@dataclass(frozen=True)
class PreprocessConfig(ConfigBase):
    """How frames become model inputs; stored in every checkpoint and part of the frame-cache key.

    ``image_hw`` is the network input size; frames are resized to it (aspect kept as in the
    recording when the ratio matches, 4:3 by default for the sim's 160x120 cameras). ``patch_px``
    is the π_hi patch grid pitch at that size: one world point per patch centre (0: no grid, π_lo).
    """

    cameras: tuple[str, ...] = ("left", "right")
    image_hw: tuple[int, int] = (72, 96)
    patch_px: int = 12
    max_depth_m: float = 1.5
    depth_cameras: tuple[str, ...] = ("left", "right")  # cameras whose depth the policy needs

    def __post_init__(self) -> None:
        h, w = self.image_hw
        if not self.cameras:
            raise TrainingError("preprocessing: at least one camera is needed")
        if h < 8 or w < 8:
            raise TrainingError(f"preprocessing: image_hw {self.image_hw} is too small (at least 8x8)")
        if self.patch_px < 0 or (self.patch_px and (h % self.patch_px or w % self.patch_px)):
            raise TrainingError(f"preprocessing: patch_px {self.patch_px} must divide image_hw {self.image_hw} (0: no patch grid)")
        if not self.max_depth_m > 0:
            raise TrainingError(f"preprocessing: max_depth_m must be > 0, got {self.max_depth_m}")
        if not set(self.depth_cameras) <= set(self.cameras):
            raise TrainingError(f"preprocessing: depth_cameras {self.depth_cameras} must be among cameras {self.cameras}")

    @property
    def grid_hw(self) -> tuple[int, int]:
        return self.image_hw[0] // self.patch_px, self.image_hw[1] // self.patch_px

    def cache_key(self) -> str:
        """What the frame cache depends on (the resize, not the patch grid)."""
        d = {"cameras": list(self.cameras), "image_hw": list(self.image_hw), "depth_cameras": list(self.depth_cameras),
             "v": 1}
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]


@dataclass
class CameraCalib:
    """Calibration of one camera at the network's input size: ``K`` (3, 3), ``T_world_optical`` (4, 4)."""

    K: np.ndarray
    T_world_optical: np.ndarray
    has_depth: bool = True


@dataclass
class Frames:
    """One time step of resized frames: ``rgb[cam]`` (H, W, 3) uint8, ``depth_mm[cam]`` (H, W) uint16."""

    rgb: dict[str, np.ndarray]
    depth_mm: dict[str, np.ndarray] = field(default_factory=dict)


def resize_rgb(img: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """(H0, W0, 3) uint8 -> (H, W, 3) uint8, area interpolation (anti-aliased downscale)."""
    h, w = hw
    if img.shape[:2] == (h, w):
        return np.ascontiguousarray(img)
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)


def resize_depth(depth_mm: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """(H0, W0) uint16 -> (H, W) uint16, nearest: averaging would invent depths across edges and holes."""
    h, w = hw
    if depth_mm.shape == (h, w):
        return np.ascontiguousarray(depth_mm)
    return cv2.resize(depth_mm, (w, h), interpolation=cv2.INTER_NEAREST)


def rgb_chw(img: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) uint8 -> (3, H, W) float32 0..1, into ``out`` when given (one pass, no temporary)."""
    out = np.empty((3, *img.shape[:2]), np.float32) if out is None else out
    return np.divide(img.transpose(2, 0, 1), np.float32(255.0), out=out, dtype=np.float32)


def calib_at_size(K: np.ndarray, width: int, height: int, T_world_optical: np.ndarray, hw: tuple[int, int],
                  has_depth: bool = True) -> CameraCalib:
    """Calibration of a ``width x height`` camera resized to ``hw``."""
    h, w = hw
    return CameraCalib(geo.scale_intrinsics(K, w / width, h / height), np.asarray(T_world_optical, float), has_depth)


def patch_centres_px(cfg: PreprocessConfig) -> np.ndarray:
    """Pixel coordinates (P, 2) (u, v) of the patch centres at the input size, row-major over the grid."""
    return _patch_centres(cfg.grid_hw, cfg.patch_px).copy()


@functools.lru_cache(maxsize=16)
def _patch_centres(grid_hw: tuple[int, int], p: int) -> np.ndarray:
    gh, gw = grid_hw
    v, u = np.mgrid[0:gh, 0:gw].astype(np.float64)
    return np.stack([u.ravel() * p + (p - 1) / 2, v.ravel() * p + (p - 1) / 2], axis=1)


def patch_points(depth_mm: np.ndarray, calib: CameraCalib, cfg: PreprocessConfig) -> tuple[np.ndarray, np.ndarray]:
    """World points (P, 3) of the patch centres and a validity flag (P,).

    Each patch's depth is the median of its valid pixels (robust at object edges). A patch with no
    valid pixel, or depth beyond ``max_depth_m``, is flagged invalid and its point set to 0 — never
    a point at the camera origin.
    """
    z = patch_median_depth_m(depth_mm, cfg)
    valid = np.isfinite(z) & (z > 0) & (z <= cfg.max_depth_m)
    pts = geo.unproject_pixels(_patch_centres(cfg.grid_hw, cfg.patch_px), np.where(valid, z, 1.0), calib.K,
                               calib.T_world_optical)
    pts[~valid] = 0.0
    return pts, valid


def patch_median_depth_m(depth_mm: np.ndarray, cfg: PreprocessConfig) -> np.ndarray:
    """(P,) median depth in metres of each patch's valid (> 0) pixels, NaN for a patch without one:
    ``np.nanmedian`` of the patch, by one sort of every patch with the holes sorted last (masked
    medians cost 1 ms a camera)."""
    gh, gw = cfg.grid_hw
    p = cfg.patch_px
    d = depth_mm.astype(np.float64).reshape(gh, p, gw, p).transpose(0, 2, 1, 3).reshape(gh * gw, p * p) / 1000.0
    hole = ~(d > 0)  # zeros and NaN
    d[hole] = np.inf
    d.sort(axis=1)
    n = p * p - hole.sum(axis=1)
    rows = np.arange(gh * gw)
    lo, hi = d[rows, np.maximum(n - 1, 0) // 2], d[rows, n // 2]
    return np.where(n > 0, (lo + hi) / 2, np.nan)


def heatmaps_for(keypoints_world: np.ndarray, calib: CameraCalib, hw: tuple[int, int]) -> np.ndarray:
    """Goal heatmaps (3, H, W) float32 of keypoints (4, 3): base, left tip, right tip (ghost_logs.geometry)."""
    return geo.goal_heatmaps(keypoints_world, calib.K, calib.T_world_optical, hw[0], hw[1])


def heatmaps_many(keypoints_world: np.ndarray, calibs: list[CameraCalib], hw: tuple[int, int]) -> np.ndarray:
    """:func:`heatmaps_for` of one goal in many camera poses at once: (len(calibs), 3, H, W) float32."""
    K = np.stack([c.K for c in calibs])
    T = np.stack([c.T_world_optical for c in calibs])
    return geo.goal_heatmaps(keypoints_world, K, T, hw[0], hw[1])


def gripper_state(keypoints: np.ndarray) -> np.ndarray:
    """Keypoints (4, 3) -> gripper token (10,): base position m, 6D rotation, opening m.

    The same for a robot gripper and a human hand (palm, thumb, index play base, left, right)."""
    T, opening = geo.gripper_pose_from_keypoints(keypoints)
    return np.concatenate([T[:3, 3], geo.rotation_6d_from_matrix(T[:3, :3]), [opening]]).astype(np.float32)


def embodiment_id(embodiment: str, kind: str = "") -> int:
    """0 robot, 1 human hand (the learned embodiment token)."""
    return 1 if kind == "human" or embodiment.lower().startswith("human") else 0


def preprocess_observation(
    cfg: PreprocessConfig,
    color: dict[str, np.ndarray],
    depth_mm: dict[str, np.ndarray],
    cameras: dict[str, Any],
    camera_poses: dict[str, np.ndarray] | None = None,
) -> tuple[Frames, dict[str, CameraCalib]]:
    """A live (or recorded) observation -> resized frames and calibration at the input size.

    ``cameras``: name -> an object with ``K``, ``width``, ``height``, ``T_world_optical`` and
    ``has_depth`` (a ``CameraSpec``); ``camera_poses`` overrides the pose of a moving camera.
    """
    frames = Frames({}, {})
    calibs: dict[str, CameraCalib] = {}
    for cam in cfg.cameras:
        if cam not in color or cam not in cameras:
            raise TrainingError(f"observation has no camera {cam!r} (has {sorted(color)}); the policy was trained on {list(cfg.cameras)}")
        spec = cameras[cam]
        T = (camera_poses or {}).get(cam, getattr(spec, "T_world_optical", None))
        if T is None:
            raise TrainingError(f"camera {cam!r}: no world pose for this step")
        frames.rgb[cam] = resize_rgb(color[cam], cfg.image_hw)
        if cam in cfg.depth_cameras:
            if cam not in depth_mm:
                raise TrainingError(f"camera {cam!r} has no depth image; π_hi needs RGB-D for {list(cfg.depth_cameras)}")
            frames.depth_mm[cam] = resize_depth(depth_mm[cam], cfg.image_hw)
        calibs[cam] = calib_at_size(spec.K, spec.width, spec.height, T, cfg.image_hw, bool(getattr(spec, "has_depth", True)))
    return frames, calibs


def hi_inputs(cfg: PreprocessConfig, frames: Frames, calibs: dict[str, CameraCalib], gripper: np.ndarray,
              instruction_emb: np.ndarray, embodiment: int) -> dict[str, np.ndarray]:
    """One π_hi sample (no batch axis): ``rgb`` (N, 3, H, W) float32 0..1, ``patch_xyz`` (N, P, 3),
    ``patch_valid`` (N, P), ``gripper`` (10,), ``instruction_emb`` (384,), ``embodiment`` ()."""
    rgb, xyz, valid = [], [], []
    for cam in cfg.cameras:
        pts, ok = patch_points(frames.depth_mm[cam], calibs[cam], cfg)
        rgb.append(rgb_chw(frames.rgb[cam]))
        xyz.append(pts.astype(np.float32))
        valid.append(ok)
    return {"rgb": np.stack(rgb), "patch_xyz": np.stack(xyz), "patch_valid": np.stack(valid),
            "gripper": np.asarray(gripper, np.float32), "instruction_emb": np.asarray(instruction_emb, np.float32),
            "embodiment": np.int64(embodiment)}


def lo_inputs(cfg: PreprocessConfig, history: list[tuple[Frames, dict[str, CameraCalib]]], states: np.ndarray,
              goal_keypoints: np.ndarray | None, instruction_emb: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """One π_lo / DP observation (no batch axis) from the last To preprocessed observations (oldest
    first): ``rgb`` and ``heatmaps`` (To, N, 3, H, W), ``state`` (To, 10), ``instruction_emb``."""
    To, N = len(history), len(cfg.cameras)
    rgb = np.zeros((To, N, 3, *cfg.image_hw), np.float32)
    heat = np.ones_like(rgb)
    for a, (frames, calibs) in enumerate(history):
        for b, cam in enumerate(cfg.cameras):
            rgb_chw(frames.rgb[cam], out=rgb[a, b])
            if goal_keypoints is not None:
                heat[a, b] = heatmaps_for(goal_keypoints, calibs[cam], cfg.image_hw)
    out = {"rgb": rgb, "heatmaps": heat, "state": np.asarray(states, np.float32).reshape(To, -1)}
    if instruction_emb is not None:
        out["instruction_emb"] = np.asarray(instruction_emb, np.float32)
    return out


def as_batch(sample: dict[str, np.ndarray], device: str = "cpu") -> dict[str, Any]:
    """A sample dict -> tensors with a batch axis of 1, for ``predict_goal`` / ``predict_actions``."""
    import torch

    return {k: torch.from_numpy(np.asarray(v)[None]).to(device) for k, v in sample.items()}
