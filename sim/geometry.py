"""Small rigid-body helpers for the simulator (numpy only).

Conventions: rotations are (3, 3) matrices ``R_world_x``; transforms (4, 4) ``T_world_x``;
quaternions are MuJoCo's (w, x, y, z). The 6D rotation is the first two columns of R, column by
column: ``[R00, R10, R20, R01, R11, R21]`` (Zhou et al. 2019), as in ``EndEffectorAction.msg``.
"""

from __future__ import annotations

import numpy as np

# MuJoCo cameras look along -z with y up; the platform's optical frame is z forward, x right,
# y down (REP-103). T_world_optical = T_world_mjcam @ MJCAM_TO_OPTICAL.
MJCAM_TO_OPTICAL = np.diag([1.0, -1.0, -1.0, 1.0])


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def rotation_6d(R: np.ndarray) -> np.ndarray:
    """(3, 3) -> (6,): first column then second column."""
    return np.concatenate([R[:, 0], R[:, 1]])


def matrix_from_rotation_6d(r6: np.ndarray) -> np.ndarray:
    """(6,) -> (3, 3) by Gram-Schmidt, so a slightly noisy 6D vector still gives a rotation."""
    a, b = np.asarray(r6[:3], float), np.asarray(r6[3:6], float)
    x = a / np.linalg.norm(a)
    b = b - x * (x @ b)
    y = b / np.linalg.norm(b)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """(3, 3) -> (4,) MuJoCo (w, x, y, z) quaternion with w >= 0."""
    m = R
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def rot_z(yaw_rad: float) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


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


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """Pinhole K (3, 3) of a MuJoCo camera: square pixels, vertical field of view ``fovy_deg``.

    Pixel centres at integer coordinates (OpenCV/ROS), so the principal point of a centred
    OpenGL frustum is ((W-1)/2, (H-1)/2).
    """
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def project(K: np.ndarray, T_world_optical: np.ndarray, points_world: np.ndarray) -> np.ndarray:
    """(N, 3) world points -> (N, 2) pixels (u right, v down); points behind the camera give NaN."""
    T_optical_world = np.linalg.inv(T_world_optical)
    p = points_world @ T_optical_world[:3, :3].T + T_optical_world[:3, 3]
    uv = (p @ K.T)[:, :2] / p[:, 2:3]
    uv[p[:, 2] <= 0] = np.nan
    return uv
