"""The episode view draws keypoints where a direct pinhole projection (float64, by hand) puts them,
for fixed cameras and for the wrist camera through the step's ee pose."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from ghost_logs.analysis.episode_view import KEYPOINT_RGB, EpisodeView, Overlays
from ghost_logs.catalog.catalog import Catalog
from ghost_logs.errors import CatalogError
from ghost_logs.log.reader import EpisodeReader


def pinhole(point_w: np.ndarray, K: np.ndarray, T_world_optical: np.ndarray, scale: float) -> tuple[int, int]:
    R, t = T_world_optical[:3, :3], T_world_optical[:3, 3]
    x, y, z = R.T @ (point_w - t)
    u, v = K[0, 0] * x / z + K[0, 2], K[1, 1] * y / z + K[1, 2]
    return round((u + 0.5) * scale - 0.5), round((v + 0.5) * scale - 0.5)  # pixel centres of the resized image


@pytest.mark.parametrize("step", [2, 9])
def test_keypoints_are_drawn_at_their_projection(template_ws, step):
    with Catalog(template_ws) as cat:
        eid = cat.episodes(columns=["episode_id", "path"]).filter(
            pl.col("path").str.contains("oracle-mug-in-bin-900"))["episode_id"][0]
        view = EpisodeView(cat, eid)
        cams = {r["camera"]: r for r in view.cameras.iter_rows(named=True)}
        assert set(cams) == {"left", "right", "wrist"}
        on = {f.camera: f.rgb for f in view.frames(step, Overlays(subgoal=False, gmm=False, display_width_px=320))}
        off = {f.camera: f.rgb for f in view.frames(step, Overlays(keypoints=False, subgoal=False, gmm=False,
                                                                       display_width_px=320))}
        view.close()
    with EpisodeReader(view.path) as r:
        s = r.step(step)
        centre = s.keypoints[3]
        ee = s.ee_pose
    checked = set()
    for name, cam in cams.items():
        K = np.asarray(cam["K"])
        T = np.asarray(cam["T_world_optical"]) if cam["parent_frame"] == "world" else ee @ np.asarray(cam["T_parent_optical"])
        scale = 320 / cam["width_px"]
        u, v = pinhole(centre, K, T, scale)
        img = on[name]
        if 0 <= u < img.shape[1] and 0 <= v < img.shape[0]:
            assert tuple(img[v, u]) == KEYPOINT_RGB[3], (name, u, v, img[v, u])
            assert tuple(off[name][v, u]) != KEYPOINT_RGB[3]
            checked.add(name)
    assert "wrist" in checked and len(checked) >= 2, checked


def test_out_of_range_step_and_unknown_episode(template_ws):
    with Catalog(template_ws) as cat:
        eid = cat.episodes("kind = 'teleop'", columns=["episode_id", "path"]).filter(
            pl.col("path").str.contains("teleop0"))["episode_id"][0]
        view = EpisodeView(cat, eid)
        with pytest.raises(CatalogError, match="out of range"):
            view.frames(view.num_steps)
        with pytest.raises(CatalogError, match="not in the catalog"):
            EpisodeView(cat, "no-such-episode")


def test_goal_heatmap_peaks_at_the_next_subgoal(template_ws):
    with Catalog(template_ws) as cat:
        eid = cat.episodes(columns=["episode_id", "path"]).filter(
            pl.col("path").str.contains("rollout-ghost-mug-in-bin-100"))["episode_id"][0]
        view = EpisodeView(cat, eid)
        step = 3
        sub = view.next_subgoal(step)
        bare = Overlays(keypoints=False, subgoal=False, gmm=False, heatmap=False, display_width_px=320)
        heat = Overlays(keypoints=False, subgoal=False, gmm=False, heatmap=True, display_width_px=320)
        off = {f.camera: f.rgb.astype(float) for f in view.frames(step, bare)}
        on = {f.camera: f.rgb.astype(float) for f in view.frames(step, heat)}
        cams = {r["camera"]: r for r in view.cameras.iter_rows(named=True)}
        view.close()
    for name, cam in cams.items():
        gain = on[name].sum(-1) - 0.5 * off[name].sum(-1)  # = half the colour map's brightness
        v, u = np.unravel_index(np.argmax(gain), gain.shape)
        scale = 320 / cam["width_px"]
        targets = [pinhole(np.asarray(p), np.asarray(cam["K"]), np.asarray(cam["T_world_optical"]), scale)
                   for p in np.asarray(sub["keypoints_m"])[:3]]
        assert min(np.hypot(u - tu, v - tv) for tu, tv in targets) <= 1.5 * scale, (name, (u, v), targets)


def test_a_point_on_the_cameras_plane_is_skipped_not_a_crash(template_ws):
    """A goal keypoint a hair in front of a camera (a wrist camera passing through a predicted goal)
    projects to ~1e18 px, past OpenCV's int coordinates: it is left out, the rest is drawn."""
    with Catalog(template_ws) as cat:
        eid = cat.episodes(columns=["episode_id", "path"]).filter(
            pl.col("path").str.contains("oracle-mug-in-bin-900"))["episode_id"][0]
        view = EpisodeView(cat, eid)
        cam = view.cameras.filter(pl.col("camera") == "left").row(0, named=True)
        view.close()
    T = np.asarray(cam["T_world_optical"], dtype=np.float64)
    near = T[:3, 3] + T[:3, :3] @ np.array([0.05, 0.05, 1e-19])  # z > 0, off-axis: u, v overflow int32
    far = T[:3, 3] + T[:3, :3] @ np.array([0.0, 0.0, 1.0])       # on the optical axis, 1 m out: the centre
    sub = {"keypoints_m": [near.tolist(), far.tolist(), far.tolist(), far.tolist()]}
    rgb = np.zeros((cam["height_px"], cam["width_px"], 3), np.uint8)
    frame = view._compose(cam, rgb, None, T, None, sub, None, Overlays(keypoints=False, gmm=False))
    drawn = np.argwhere(np.all(frame.rgb == (255, 0, 255), axis=-1))  # the sub-goal's magenta
    assert drawn.size, "the points in view are still drawn"
    cy, cx = np.asarray(cam["K"])[1][2], np.asarray(cam["K"])[0][2]
    scale = frame.rgb.shape[1] / cam["width_px"]
    assert np.abs(drawn.mean(axis=0) - [cy * scale, cx * scale]).max() < 6 * scale  # around the image centre


def test_signals_hold_the_joints_and_the_end_effector_pose_of_each_step(template_ws):
    """Joints and ee pose in the signals equal what the reader's random access gives at that step
    (the rotation checked by rebuilding the matrix from roll, pitch, yaw with explicit axis rotations)."""
    with Catalog(template_ws) as cat:
        eid = cat.episodes(columns=["episode_id", "path"]).filter(
            pl.col("path").str.contains("teleop0"))["episode_id"][0]
        view = EpisodeView(cat, eid)
        sig = view.signals()
        view.close()
    assert {"joints: position (rad; fingers m)", "end effector, world: position (m)",
            "end effector, world: rotation (deg)", "action: position (m)"} <= set(sig["group"].to_list())
    with EpisodeReader(view.path) as r:
        for k in (0, r.num_steps - 1):
            s = r.step(k)
            at = sig.filter(pl.col("step") == k)
            value = dict(zip(zip(at["group"], at["signal"], strict=True), at["value"], strict=True))
            for name, q in zip(s.joints.names, s.joints.position, strict=True):
                assert value[("joints: position (rad; fingers m)", name)] == pytest.approx(q)
            for i, axis in enumerate("xyz"):
                assert value[("end effector, world: position (m)", axis)] == pytest.approx(s.ee_pose[i, 3])
            roll, pitch, yaw = (np.radians(value[("end effector, world: rotation (deg)", a)])
                                for a in ("roll", "pitch", "yaw"))
            cz, sz, cy, sy, cx, sx = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
            R = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]]) @ np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]]) \
                @ np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
            np.testing.assert_allclose(R, s.ee_pose[:3, :3], atol=1e-9)
