"""Camera and end-effector geometry: pure numpy functions, shapes in the docstrings.

Conventions
-----------
* Frames follow REP-103: metres, radians; ``world`` is the table frame. A camera's optical frame
  ``<cam>_optical`` has z forward, x right, y down. ``T_a_b`` (4, 4) maps points in frame ``b``
  to frame ``a``: ``p_a = T_a_b @ p_b``.
* Intrinsics ``K`` (3, 3) in pixels, pixel centres at integer coordinates (OpenCV's convention).
  Distortion ``D`` is plumb_bob ``(k1, k2, p1, p2, k3)``.
* 6D rotation (Zhou et al. 2019) is the **first two columns** of ``R``, stacked column by column:
  ``[R00, R10, R20, R01, R11, R21]``; back to ``R`` by Gram-Schmidt.
* Gripper frame ``ee``: origin at the gripper base keypoint, x along the approach direction (base to
  fingertips), y from the right fingertip to the left fingertip, z = x × y.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Apply ``T_a_b`` (4, 4) to ``points_b`` (..., 3) -> (..., 3)."""
    points_b = np.asarray(points_b, dtype=np.float64)
    return points_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (4, 4)."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(3, 3) rotation and (3,) translation -> (4, 4)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _distort(xy: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Plumb-bob distortion of normalised image coordinates (..., 2)."""
    k1, k2, p1, p2, k3 = (list(np.asarray(D, dtype=np.float64).ravel()) + [0.0] * 5)[:5]
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def project_points(
    points_world: np.ndarray, K: np.ndarray, T_world_optical: np.ndarray, D: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Project world points (N, 3) into a camera: ``K`` (3, 3), ``T_world_optical`` (4, 4); or
    into M cameras at once: ``K`` (M, 3, 3), ``T_world_optical`` (M, 4, 4).

    Returns ``(uv_px (N, 2), depth_m (N,))`` — (M, N, 2) and (M, N) for M cameras; ``depth_m`` is
    z in the optical frame. Points at or behind the camera (depth <= 0) get ``uv = NaN``.
    """
    pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    K, T = np.asarray(K, dtype=np.float64), np.asarray(T_world_optical, dtype=np.float64)
    R, t = T[..., :3, :3], T[..., :3, 3]
    p_cam = (pts - t[..., None, :]) @ R  # R^T (p - t), row vectors
    z = p_cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = p_cam[..., :2] / z[..., None]
    if D is not None and np.any(np.asarray(D) != 0):
        xy = _distort(xy, D)
    uv = xy @ np.swapaxes(K[..., :2, :2], -1, -2) + K[..., None, :2, 2]
    uv[z <= 0] = np.nan
    return uv, z


def unproject_pixels(
    uv_px: np.ndarray, depth_m: np.ndarray, K: np.ndarray, T_world_optical: np.ndarray
) -> np.ndarray:
    """Lift pixels (N, 2) with z-depth (N,) metres to world points (N, 3). Assumes a rectified image."""
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(depth_m, dtype=np.float64).reshape(-1)
    x = (uv[:, 0] - K[0, 2]) / K[0, 0] * z
    y = (uv[:, 1] - K[1, 2]) / K[1, 1] * z
    return transform_points(T_world_optical, np.stack([x, y, z], axis=1))


def depth_to_points(depth_mm: np.ndarray, K: np.ndarray, T_world_optical: np.ndarray) -> np.ndarray:
    """Depth image (H, W) uint16 millimetres -> world points (H, W, 3) metres; 0 depth gives NaN."""
    h, w = depth_mm.shape
    v, u = np.mgrid[0:h, 0:w]
    z = depth_mm.astype(np.float64) / 1000.0
    pts = unproject_pixels(np.stack([u.ravel(), v.ravel()], axis=1), z.ravel(), K, T_world_optical)
    pts[z.ravel() == 0] = np.nan
    return pts.reshape(h, w, 3)


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """Pinhole K (3, 3) of a camera with square pixels and vertical field of view ``fovy_deg``."""
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def rotation_6d_from_matrix(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 6): first column then second column of ``R``."""
    R = np.asarray(R, dtype=np.float64)
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def roll_pitch_yaw_from_matrix(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3) radians with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (fixed-axis x-y-z,
    as ROS's RPY); pitch in [-pi/2, pi/2]. At pitch = ±pi/2 (gimbal lock) roll is 0, yaw takes the rest."""
    R = np.asarray(R, dtype=np.float64)
    pitch = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    locked = np.abs(R[..., 2, 0]) > 1 - 1e-12
    roll = np.where(locked, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    yaw = np.where(locked, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    return np.stack([roll, pitch, yaw], axis=-1)


def matrix_from_rotation_6d(r6: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt; exact inverse of :func:`rotation_6d_from_matrix` on rotations."""
    r6 = np.asarray(r6, dtype=np.float64)
    a1, a2 = r6[..., 0:3], r6[..., 3:6]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    a2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = a2 / np.linalg.norm(a2, axis=-1, keepdims=True)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


@dataclass(frozen=True)
class GripperGeometry:
    """Keypoint offsets in the gripper frame ``ee`` (metres). Defaults are the ViperX gripper of
    gym-aloha's model, the one the simulator's forward kinematics measures (tested there)."""

    finger_length_m: float = 0.085  # base keypoint to fingertip along x
    grasp_center_back_m: float = 0.014  # grasp centre sits this far behind the fingertips


def keypoints_from_gripper_pose(
    T_world_ee: np.ndarray, opening_m: float, geometry: GripperGeometry = GripperGeometry()
) -> np.ndarray:
    """Gripper pose (4, 4) and opening -> keypoints (4, 3): base, left tip, right tip, grasp centre."""
    L, c = geometry.finger_length_m, geometry.grasp_center_back_m
    local = np.array(
        [[0.0, 0.0, 0.0], [L, opening_m / 2, 0.0], [L, -opening_m / 2, 0.0], [L - c, 0.0, 0.0]]
    )
    return transform_points(T_world_ee, local)


def gripper_pose_from_keypoints(keypoints: np.ndarray) -> tuple[np.ndarray, float]:
    """Keypoints (4, 3) -> (T_world_ee (4, 4), opening_m). Inverse of :func:`keypoints_from_gripper_pose`."""
    kp = np.asarray(keypoints, dtype=np.float64)
    base, left, right = kp[0], kp[1], kp[2]
    x = (left + right) / 2 - base
    x /= np.linalg.norm(x)
    y = left - right
    opening = float(np.linalg.norm(y))
    y = y - np.dot(y, x) * x
    if np.linalg.norm(y) < 1e-9:  # fingertips together (a closed pinch): any y normal to x will do
        helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        y = np.cross(helper, x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    return make_transform(np.stack([x, y, z], axis=1), base), opening


def ee_heatmaps(points_px: np.ndarray, height: int, width: int) -> np.ndarray:
    """End-effector heatmaps of the paper: ``H(x, y) = sqrt(||(x, y) - p|| / sqrt(h² + w²))``.

    ``points_px`` (..., C, 2) pixel coordinates (may lie outside the image) -> (..., C, H, W)
    float32, one channel per point. A NaN point (behind the camera) gives a channel of ones, "far
    everywhere". The offsets are float64, the distance and roots float32 (the channel's own
    precision: within 2 ulp of the float64 formula) — a loader renders a dozen channels per sample.
    """
    pts = np.asarray(points_px, dtype=np.float64)
    lead = pts.shape[:-1]
    pts = pts.reshape(-1, 2)
    out = np.ones((len(pts), height, width), dtype=np.float32)
    ok = np.isfinite(pts).all(axis=1)
    if ok.any():
        p = pts[ok]
        dx2 = np.square(np.arange(width) - p[:, :1]).astype(np.float32)   # (C', W) separable offsets
        dy2 = np.square(np.arange(height) - p[:, 1:]).astype(np.float32)  # (C', H)
        d = dy2[:, :, None] + dx2[:, None, :]
        np.sqrt(d, out=d)
        d *= np.float32(1.0 / np.hypot(height, width))
        out[ok] = np.sqrt(d, out=d)
    return out.reshape(*lead, height, width)


# Heatmap channels of the paper: gripper base (wrist) and the two fingertips, non-collinear.
HEATMAP_KEYPOINTS = (0, 1, 2)


def goal_heatmaps(
    keypoints_world: np.ndarray,
    K: np.ndarray,
    T_world_optical: np.ndarray,
    height: int,
    width: int,
    channels: tuple[int, ...] = HEATMAP_KEYPOINTS,
) -> np.ndarray:
    """Heatmaps (len(channels), H, W) of goal keypoints (4, 3) projected into one camera; with
    ``K`` (M, 3, 3) and ``T_world_optical`` (M, 4, 4), into M cameras at once: (M, len(channels), H, W).

    ``K`` must be the intrinsics at the heatmap's resolution (see :func:`scale_intrinsics`).
    """
    one = np.ndim(T_world_optical) == 2
    K, T = (np.asarray(a, dtype=np.float64)[None] if one else np.asarray(a, dtype=np.float64) for a in (K, T_world_optical))
    uv, _ = project_points(np.asarray(keypoints_world)[list(channels)], K, T)
    heat = ee_heatmaps(uv, height, width)
    return heat[0] if one else heat


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Intrinsics of an image resized by (sx, sy), consistent with OpenCV's pixel-centre convention."""
    K2 = np.array(K, dtype=np.float64)
    K2[0, 0] *= sx
    K2[1, 1] *= sy
    K2[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K2


def quat_xyzw_from_matrix(R: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) -> unit quaternion (4,) ``(x, y, z, w)`` (ROS order), with ``w >= 0``."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w], dtype=np.float64)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def matrix_from_quat_xyzw(q: np.ndarray) -> np.ndarray:
    """Quaternion (4,) ``(x, y, z, w)`` -> rotation (3, 3). Normalises first, so a slightly off (or
    scaled) quaternion still gives a rotation; a zero quaternion is the caller's to refuse."""
    q = np.asarray(q, dtype=np.float64).reshape(4)
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
