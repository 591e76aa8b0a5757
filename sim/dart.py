"""DART (Laskey et al., 2017): demonstrations executed with injected noise, so that they visit the
states a learned policy drifts into and show the expert's way back.

The executed action is the expert's plus seeded Gaussian noise on the position (``sigma`` m per
axis) and a small random rotation (axis-angle vector with ``sigma / lever`` rad per axis); the
gripper opening is left as the expert commanded. Actions are absolute targets, so the noise does
not accumulate: the next clean action corrects it.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ghost_logs.geometry import matrix_from_rotation_6d, rotation_6d_from_matrix


class DartNoise:
    """``noisy = DartNoise(sigma_m, lever_m, rng)(clean)`` for 10-D absolute actions."""

    def __init__(self, sigma_m: float, lever_m: float, rng: np.random.Generator) -> None:
        self.sigma_m, self.rot_std_rad, self.rng = float(sigma_m), float(sigma_m) / float(lever_m), rng

    def __call__(self, action: np.ndarray) -> np.ndarray:
        a = np.array(action, dtype=np.float64)
        a[:3] += self.rng.normal(0.0, self.sigma_m, 3)
        rotvec = self.rng.normal(0.0, self.rot_std_rad, 3)
        angle = float(np.linalg.norm(rotvec))
        if angle > 0:
            q, M = np.zeros(4), np.zeros(9)
            mujoco.mju_axisAngle2Quat(q, rotvec / angle, angle)
            mujoco.mju_quat2Mat(M, q)
            a[3:9] = rotation_6d_from_matrix(M.reshape(3, 3) @ matrix_from_rotation_6d(a[3:9]))
        return a
