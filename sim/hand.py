"""Geometry of the simulated human hand (palm, thumb and index capsules) and its pinch.

Hand frame, the gripper's convention: x from the palm towards the fingertips, y across the pinch
(thumb at -y, index at +y). ``aperture_m`` is the distance between the thumb and index tips.
"""

from __future__ import annotations

import numpy as np

from ghost_logs.geometry import make_transform
from sim.model import HAND_FINGER_BASE_X, HAND_FINGER_BASE_Y, HAND_FINGER_LEN, HAND_GRASP_BACK

# The pinch holds an object only when the pinch centre (between thumb and index, where the
# grasp-centre keypoint is) lies inside it or within this distance of its surface.
PINCH_TOLERANCE_M = 0.004
# A finger "touches" an object closer than this (the capsules do not collide; see sim.model).
TOUCH_M = 0.002


def finger_points(aperture_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Thumb base, index base, thumb tip, index tip (hand frame, m) at a thumb-index aperture."""
    s = np.clip((aperture_m / 2 - HAND_FINGER_BASE_Y) / HAND_FINGER_LEN, -0.5, 0.9)
    c = np.sqrt(1 - s * s)
    tb = np.array([HAND_FINGER_BASE_X, -HAND_FINGER_BASE_Y, 0.0])
    ib = np.array([HAND_FINGER_BASE_X, HAND_FINGER_BASE_Y, 0.0])
    return tb, ib, tb + HAND_FINGER_LEN * np.array([c, -s, 0.0]), ib + HAND_FINGER_LEN * np.array([c, s, 0.0])


def hand_keypoints(T_world_hand: np.ndarray, aperture_m: float) -> np.ndarray:
    """(4, 3) world m: palm, thumb tip, index tip, grasp centre (the pinch centre)."""
    R, p = T_world_hand[:3, :3], T_world_hand[:3, 3]
    _, _, thumb_tip, index_tip = finger_points(aperture_m)
    thumb, index = p + R @ thumb_tip, p + R @ index_tip
    centre = 0.5 * (thumb + index) - R[:, 0] * HAND_GRASP_BACK
    return np.stack([p.copy(), thumb, index, centre])


def hand_pose_for_grasp_centre(R_world_hand: np.ndarray, grasp_centre: np.ndarray, aperture_m: float) -> np.ndarray:
    """(4, 4) T_world_hand that puts the pinch centre at ``grasp_centre`` with orientation ``R``."""
    kp = hand_keypoints(make_transform(R_world_hand, np.zeros(3)), aperture_m)
    return make_transform(R_world_hand, np.asarray(grasp_centre, float) - kp[3])
