from __future__ import annotations

import cv2
import numpy as np
import pytest

from ghost_logs import geometry as g
from ghost_logs.testing.episodes import look_at


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


@pytest.fixture
def camera():
    K = np.array([[300.0, 0, 159.5], [0, 310.0, 119.5], [0, 0, 1]])
    T = look_at(np.array([0.6, -0.5, 0.7]), np.array([0.0, 0.0, 0.0]))
    return K, T


def test_project_unproject_round_trip(camera):
    K, T = camera
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.3, 0.3, (50, 3))
    uv, z = g.project_points(pts, K, T)
    assert np.all(z > 0)
    back = g.unproject_pixels(uv, z, K, T)
    np.testing.assert_allclose(back, pts, atol=1e-9)


def test_projection_matches_opencv_with_distortion(camera):
    K, T = camera
    D = np.array([0.1, -0.05, 0.001, -0.002, 0.01])
    pts = np.random.default_rng(1).uniform(-0.2, 0.2, (20, 3))
    uv, _ = g.project_points(pts, K, T, D)
    T_cam = g.invert_transform(T)
    rvec, _ = cv2.Rodrigues(T_cam[:3, :3])
    ref, _ = cv2.projectPoints(pts, rvec, T_cam[:3, 3], K, D)
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-6)


def test_points_behind_camera_have_no_pixel(camera):
    K, T = camera
    behind = g.transform_points(T, np.array([[0.0, 0.0, -1.0]]))
    uv, z = g.project_points(behind, K, T)
    assert z[0] < 0 and np.all(np.isnan(uv))


def test_optical_frame_convention_z_forward_y_down(camera):
    K, T = camera
    # a point straight ahead lands on the principal point; one "down" in the optical frame lands lower
    ahead = g.transform_points(T, np.array([[0.0, 0.0, 1.0], [0.0, 0.1, 1.0]]))
    uv, _ = g.project_points(ahead, K, T)
    np.testing.assert_allclose(uv[0], K[:2, 2])
    assert uv[1, 1] > uv[0, 1]


def test_depth_to_points_matches_unproject(camera):
    K, T = camera
    depth = np.full((240, 320), 800, dtype=np.uint16)
    depth[0, 0] = 0
    pts = g.depth_to_points(depth, K, T)
    assert np.all(np.isnan(pts[0, 0]))
    np.testing.assert_allclose(pts[10, 20], g.unproject_pixels(np.array([[20, 10]]), np.array([0.8]), K, T)[0])


def test_rotation_6d_round_trip_and_layout():
    rng = np.random.default_rng(2)
    Rs = np.stack([random_rotation(rng) for _ in range(20)])
    r6 = g.rotation_6d_from_matrix(Rs)
    assert r6.shape == (20, 6)
    np.testing.assert_array_equal(r6[0, :3], Rs[0, :, 0])  # first column first
    np.testing.assert_array_equal(r6[0, 3:], Rs[0, :, 1])
    np.testing.assert_allclose(g.matrix_from_rotation_6d(r6), Rs, atol=1e-12)


def test_rotation_6d_gram_schmidt_repairs_noise():
    R = g.matrix_from_rotation_6d(np.array([1.0, 0.1, 0.0, 0.05, 2.0, 0.0]))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)


def test_keypoints_gripper_pose_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(10):
        T = g.make_transform(random_rotation(rng), rng.normal(size=3))
        opening = rng.uniform(0.0, 0.08)
        kp = g.keypoints_from_gripper_pose(T, opening)
        assert kp.shape == (4, 3)
        np.testing.assert_allclose(np.linalg.norm(kp[1] - kp[2]), opening, atol=1e-12)
        T2, opening2 = g.gripper_pose_from_keypoints(kp)
        np.testing.assert_allclose(T2, T, atol=1e-9)
        assert np.isclose(opening2, opening)


def test_gripper_pose_of_a_closed_pinch_is_a_valid_pose():
    T = g.make_transform(np.eye(3), np.array([0.1, 0.2, 0.3]))
    kp = g.keypoints_from_gripper_pose(T, 0.0)
    T2, opening = g.gripper_pose_from_keypoints(kp)
    assert opening == 0.0 and np.all(np.isfinite(T2))
    np.testing.assert_allclose(T2[:3, 3], T[:3, 3])
    np.testing.assert_allclose(T2[:3, 0], T[:3, 0], atol=1e-12)  # the approach axis is still known
    np.testing.assert_allclose(T2[:3, :3] @ T2[:3, :3].T, np.eye(3), atol=1e-12)


def test_heatmap_formula():
    h, w = 48, 64
    H = g.ee_heatmaps(np.array([[10.0, 20.0], [np.nan, np.nan]]), h, w)
    assert H.shape == (2, h, w) and H.dtype == np.float32
    assert H[0, 20, 10] == 0.0
    diag = np.hypot(h, w)
    assert np.isclose(H[0, 0, 0], np.sqrt(np.hypot(10, 20) / diag), atol=1e-6)
    assert np.isclose(H[0, 47, 63], np.sqrt(np.hypot(53, 27) / diag), atol=1e-6)
    assert np.all(H[1] == 1.0)  # a point behind the camera is "far everywhere"
    assert H[0].min() >= 0 and H[0].max() <= 1


def test_goal_heatmaps_minimum_at_projection(camera):
    K, T = camera
    kp = np.array([[0.0, 0.0, 0.05], [0.02, 0.04, 0.1], [0.02, -0.04, 0.1], [0.05, 0.0, 0.1]])
    Ks = g.scale_intrinsics(K, 0.5, 0.5)
    H = g.goal_heatmaps(kp, Ks, T, 120, 160)
    assert H.shape == (3, 120, 160)
    uv, _ = g.project_points(kp[:3], Ks, T)
    for c in range(3):
        v, u = np.unravel_index(np.argmin(H[c]), H[c].shape)
        assert abs(u - uv[c, 0]) <= 0.5 and abs(v - uv[c, 1]) <= 0.5


def test_heatmaps_of_many_cameras_match_opencv_and_the_float64_formula():
    """Goal heatmaps rendered for M camera poses in one batch: each channel is the paper's formula
    in float64 around OpenCV's projection of that keypoint (within float32 rounding), a keypoint
    behind a camera a channel of ones; one camera alone gives the same maps."""
    rng = np.random.default_rng(4)
    h, w = 24, 32
    K = g.scale_intrinsics(np.array([[300.0, 0, 159.5], [0, 310.0, 119.5], [0, 0, 1]]), w / 320, h / 240)
    Ts = np.stack([look_at(rng.uniform([0.4, -0.6, 0.5], [0.8, 0.6, 0.9]), rng.uniform(-0.05, 0.05, 3)) for _ in range(5)])
    kp = np.vstack([rng.uniform(-0.1, 0.1, (3, 3)), [[0.0, 0.0, 0.0]]])
    kp[2] = Ts[1, :3, 3] - 0.05 * Ts[1, :3, 2]  # right tip behind camera 1
    heat = g.goal_heatmaps(kp, np.stack([K] * len(Ts)), Ts, h, w)
    assert heat.shape == (5, 3, h, w) and heat.dtype == np.float32
    xs, ys = np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)[:, None]
    behind = []
    for m, T in enumerate(Ts):
        T_cam = np.linalg.inv(T)
        for c in range(3):
            if (T_cam @ np.append(kp[c], 1))[2] <= 0:
                assert np.all(heat[m, c] == 1.0)
                behind.append((m, c))
                continue
            rvec, _ = cv2.Rodrigues(T_cam[:3, :3])
            (u, v), = cv2.projectPoints(kp[c : c + 1], rvec, T_cam[:3, 3], K, None)[0][:, 0]
            want = np.sqrt(np.hypot(xs - u, ys - v) / np.hypot(h, w))
            np.testing.assert_allclose(heat[m, c], want, rtol=3e-7, atol=1e-7)
        np.testing.assert_array_equal(g.goal_heatmaps(kp, K, T, h, w), heat[m])
    assert (1, 2) in behind and len(behind) < 5  # both cases were checked


def test_scale_intrinsics_consistent_with_resize(camera):
    K, T = camera
    p = np.array([[0.05, 0.02, 0.0]])
    uv, _ = g.project_points(p, K, T)
    uv2, _ = g.project_points(p, g.scale_intrinsics(K, 0.25, 0.25), T)
    np.testing.assert_allclose(uv2, (uv + 0.5) * 0.25 - 0.5, atol=1e-9)


def test_quaternion_round_trip_on_random_rotations():
    rng = np.random.default_rng(4)
    # random rotations, plus half turns about each axis, which take the trace <= 0 branches
    Rs = [random_rotation(rng) for _ in range(200)] + [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
                                                        np.diag([-1.0, -1.0, 1.0])]
    for R in Rs:
        q = g.quat_xyzw_from_matrix(R)
        assert q.shape == (4,) and np.isclose(np.linalg.norm(q), 1.0)
        np.testing.assert_allclose(g.matrix_from_quat_xyzw(q), R, atol=1e-12)


def test_quaternion_from_matrix_has_w_nonnegative():
    rng = np.random.default_rng(5)
    for _ in range(200):
        assert g.quat_xyzw_from_matrix(random_rotation(rng))[3] >= 0
    np.testing.assert_allclose(g.quat_xyzw_from_matrix(np.eye(3)), [0, 0, 0, 1])
    # 90 degrees about z: (0, 0, sin 45, cos 45), the w >= 0 one of the two
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(g.quat_xyzw_from_matrix(Rz), [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)


def test_matrix_from_quaternion_normalises_a_scaled_quaternion():
    rng = np.random.default_rng(6)
    R = random_rotation(rng)
    q = g.quat_xyzw_from_matrix(R)
    for scale in (1e-3, 0.9, 3.0):
        np.testing.assert_allclose(g.matrix_from_quat_xyzw(scale * q), R, atol=1e-12)
    np.testing.assert_allclose(g.matrix_from_quat_xyzw(-2.0 * q), R, atol=1e-12)  # q and -q: one rotation


def _axis(axis: int, a: float) -> np.ndarray:
    """The rotation by ``a`` rad about x, y or z, written out."""
    c, s = np.cos(a), np.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def test_roll_pitch_yaw_recovers_the_angles_rz_ry_rx_were_built_from():
    rng = np.random.default_rng(7)
    angles = np.column_stack([rng.uniform(-np.pi, np.pi, 500), rng.uniform(-np.pi / 2 + 1e-4, np.pi / 2 - 1e-4, 500),
                              rng.uniform(-np.pi, np.pi, 500)])
    Rs = np.stack([_axis(2, y) @ _axis(1, p) @ _axis(0, r) for r, p, y in angles])
    np.testing.assert_allclose(g.roll_pitch_yaw_from_matrix(Rs), angles, atol=1e-9)  # batched as (N, 3, 3)
    for pitch in (np.pi / 2, -np.pi / 2):  # gimbal lock: the angles differ, the rotation is the same
        R = _axis(2, 0.4) @ _axis(1, pitch) @ _axis(0, -0.3)
        r, p, y = g.roll_pitch_yaw_from_matrix(R)
        assert r == 0.0 and p == pytest.approx(pitch)
        np.testing.assert_allclose(_axis(2, y) @ _axis(1, p) @ _axis(0, r), R, atol=1e-9)
