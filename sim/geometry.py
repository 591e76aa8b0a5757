"""The simulator's own rigid-body helpers: only what is specific to MuJoCo or to the scripted expert.

Everything else (transforms, the 6D rotation, quaternions, intrinsics, projection) is
``ghost_logs.geometry``, the platform's one implementation, whose conventions hold here too:
rotations are (3, 3) matrices ``R_world_x``, transforms (4, 4) ``T_world_x``. MuJoCo orders
quaternions (w, x, y, z), the platform (x, y, z, w): :func:`quat_wxyz_from_matrix` reorders.
"""

from __future__ import annotations

import numpy as np

from ghost_logs.geometry import quat_xyzw_from_matrix

# MuJoCo cameras look along -z with y up; the platform's optical frame is z forward, x right,
# y down (REP-103). T_world_optical = T_world_mjcam @ MJCAM_TO_OPTICAL.
MJCAM_TO_OPTICAL = np.diag([1.0, -1.0, -1.0, 1.0])


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """(3, 3) -> (4,) MuJoCo (w, x, y, z) quaternion with w >= 0."""
    x, y, z, w = quat_xyzw_from_matrix(R)
    return np.array([w, x, y, z])


def top_down_rotation(jaw_yaw_rad: float) -> np.ndarray:
    """R_world_gripper pointing straight down (gripper x = -z world) with the jaw axis (gripper y)
    horizontal at ``jaw_yaw_rad`` from world +x."""
    x = np.array([0.0, 0.0, -1.0])
    y = np.array([np.cos(jaw_yaw_rad), np.sin(jaw_yaw_rad), 0.0])
    return np.stack([x, y, np.cross(x, y)], axis=1)


def look_at_xyaxes(pos: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """MuJoCo camera ``xyaxes`` (6,) for a camera at ``pos`` looking at ``target`` (-z forward)."""
    d = np.asarray(target, float) - np.asarray(pos, float)
    d /= np.linalg.norm(d)
    x = np.cross(d, up)
    x /= np.linalg.norm(x)
    y = np.cross(x, d)
    return np.concatenate([x, y])


def slerp_rotation(R0: np.ndarray, R1: np.ndarray, s: float) -> np.ndarray:
    """Geodesic interpolation between rotations, s in [0, 1]."""
    dR = R0.T @ R1
    angle = np.arccos(np.clip((np.trace(dR) - 1.0) / 2.0, -1.0, 1.0))
    if angle < 1e-9:
        return R1.copy()
    axis = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]])
    n = np.linalg.norm(axis)
    if n < 1e-9:  # 180 degrees: any perpendicular axis; pick from the symmetric part
        w, v = np.linalg.eigh(dR + np.eye(3))
        axis = v[:, np.argmax(w)]
    else:
        axis = axis / n
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = s * angle
    return R0 @ (np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * (K @ K))
