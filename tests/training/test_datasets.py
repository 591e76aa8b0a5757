"""π_hi / π_lo datasets from splits: targets, geometry, batch format, frame cache."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from ghost_logs.catalog.catalog import Catalog
from ghost_logs.log.reader import EpisodeReader
from ghost_logs.workspace import Workspace
from tests.training.train_fixtures import TINY_PRE, workspace  # noqa: F401
from training import frame_cache
from training.data import HiDataConfig, HiDataset, LoDataConfig, LoDataset, split_episodes
from training.preprocess import CameraCalib, PreprocessConfig, patch_median_depth_m, patch_points


def pinhole(p_world: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """Independent projection: world point -> pixel (u, v), written out by hand."""
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    x, y, z = R.T @ (p_world - t)
    return np.array([K[0, 0] * x / z + K[0, 2], K[1, 1] * y / z + K[1, 2]])


def test_hi_target_is_the_first_subgoal_strictly_after_t(workspace) -> None:  # noqa: F811
    _, eps = split_episodes(workspace, "all")
    ds = HiDataset(eps, TINY_PRE, workspace, HiDataConfig(), progress=False)
    with Catalog(workspace) as cat:
        sg = cat.subgoals().to_dicts()
    checked = {0: 0, 1: 0}
    for i in range(0, len(ds), 7):
        item = ds[i]
        ep = ds.episodes[int(item["episode"])]
        t = int(item["step"])
        want_source = "annotation" if ep.kind == "human" else "gripper"
        rows = sorted((r for r in sg if r["episode_id"] == ep.episode_id and r["source"] == want_source), key=lambda r: r["step"])
        nxt = next(r for r in rows if r["step"] > t)
        np.testing.assert_allclose(item["target"], np.array(nxt["keypoints_m"]), atol=1e-6)
        assert int(item["embodiment"]) == (1 if ep.kind == "human" else 0)
        checked[int(item["embodiment"])] += 1
    assert checked[0] > 0 and checked[1] > 0


def test_the_episode_start_is_repeated_and_nothing_else(workspace) -> None:  # noqa: F811
    """Each of an episode's first K steps is a row R times, every other step before its last
    sub-goal (the catalog's) once; the default config (validation's) repeats nothing."""
    _, eps = split_episodes(workspace, "all")
    K, R = 3, 4
    ds = HiDataset(eps, TINY_PRE, workspace, HiDataConfig(start_steps=K, start_repeat=R), progress=False)
    plain = HiDataset(eps, TINY_PRE, workspace, HiDataConfig(), progress=False)
    with Catalog(workspace) as cat:
        sg = cat.subgoals().to_dicts()
    for e, ep in enumerate(ds.episodes):
        source = "annotation" if ep.kind == "human" else "gripper"
        last = max(r["step"] for r in sg if r["episode_id"] == ep.episode_id and r["source"] == source)
        counts = np.bincount(ds.samples[ds.samples[:, 0] == e, 1], minlength=last)
        assert len(counts) == last and np.all(counts[:K] == R) and np.all(counts[K:] == 1), ep.episode_id
        assert np.all(np.bincount(plain.samples[plain.samples[:, 0] == e, 1]) == 1)


def test_heatmap_minimum_lands_on_the_projected_target(workspace) -> None:  # noqa: F811
    """The heatmaps the π_lo dataset feeds the model: each channel's minimum is the pixel of that
    keypoint of the sample's goal, projected by hand with the recording's intrinsics scaled to
    the input size (not the dataset's calibration code)."""
    pre = PreprocessConfig(cameras=("left", "right"), image_hw=TINY_PRE.image_hw, patch_px=0, depth_cameras=())
    _, eps = split_episodes(workspace, "robot")
    ds = LoDataset(eps, pre, workspace, LoDataConfig(), progress=False)
    h, w = pre.image_hw
    checks = 0
    for i in range(0, len(ds), 4):
        item = ds[i]
        ep = ds.episodes[int(item["episode"])]
        with EpisodeReader(ep.path) as r:
            specs = {c: r.cameras[c] for c in pre.cameras}
        for ci, cam in enumerate(pre.cameras):
            spec = specs[cam]
            sx, sy = w / spec.width, h / spec.height
            K = np.array([[spec.K[0, 0] * sx, 0, (spec.K[0, 2] + 0.5) * sx - 0.5],
                          [0, spec.K[1, 1] * sy, (spec.K[1, 2] + 0.5) * sy - 0.5], [0, 0, 1]])
            hm = item["heatmaps"][-1, ci]  # the current frame's (obs_horizon's last) heatmaps of this camera
            for c in range(3):  # base, left tip, right tip
                u, v = pinhole(item["goal"][c].astype(np.float64), K, spec.T_world_optical)
                if 0.5 <= u < w - 0.5 and 0.5 <= v < h - 0.5:  # in view: the minimum is the nearest pixel
                    vv, uu = np.unravel_index(np.argmin(hm[c]), hm[c].shape)
                    assert abs(uu - u) <= 0.5 + 1e-6 and abs(vv - v) <= 0.5 + 1e-6, (i, cam, c, (uu, vv), (u, v))
                    checks += 1
    assert checks >= 20, checks  # the guard cannot let the test pass without checking


def test_patch_points_flag_missing_and_far_depth() -> None:
    pre = PreprocessConfig(image_hw=(32, 48), patch_px=16, max_depth_m=1.5)
    K = np.array([[40.0, 0, 23.5], [0, 40.0, 15.5], [0, 0, 1]])
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.9]
    depth = np.full((32, 48), 800, np.uint16)
    depth[0:16, 0:16] = 0        # patch 0: no depth at all
    depth[0:16, 16:32] = 2000    # patch 1: beyond 1.5 m
    depth[16:32, 32:48] = 0      # patch 5: half holes -> median of the valid pixels
    depth[16:24, 32:48] = 700
    pts, ok = patch_points(depth, CameraCalib(K, T), pre)
    assert ok.tolist() == [False, False, True, True, True, True]
    assert np.all(pts[~ok] == 0)
    for i, (u, v) in zip([2, 3, 4, 5], [(39.5, 7.5), (7.5, 23.5), (23.5, 23.5), (39.5, 23.5)], strict=True):
        back = pinhole(pts[i], K, T)
        np.testing.assert_allclose(back, [u, v], atol=1e-9)
        z = (np.linalg.inv(T) @ np.append(pts[i], 1))[2]
        assert abs(z - (0.7 if i == 5 else 0.8)) < 1e-9


def test_patch_depth_is_numpys_nanmedian_of_the_valid_pixels() -> None:
    """Per patch: holes (0) ignored, even and odd counts of valid pixels, one valid pixel, none."""
    pre = PreprocessConfig(image_hw=(32, 48), patch_px=8)
    rng = np.random.default_rng(5)
    depth = rng.integers(300, 2500, (32, 48)).astype(np.uint16)
    depth[rng.random((32, 48)) < np.repeat(np.repeat(rng.uniform(0, 1, (4, 6)), 8, 0), 8, 1)] = 0
    depth[0:8, 0:8] = 0
    depth[8:16, 0:8] = 0
    depth[9, 3] = 1234
    z = patch_median_depth_m(depth, pre)
    patches = depth.reshape(4, 8, 6, 8).transpose(0, 2, 1, 3).reshape(24, 64).astype(np.float64) / 1000.0
    want = [np.median(q[q > 0]) if (q > 0).any() else np.nan for q in patches]
    assert len({int((q > 0).sum()) % 2 for q in patches[2:]}) == 2  # even and odd counts both checked
    np.testing.assert_array_equal(z, want)
    assert np.isnan(z[0]) and z[6] == 1.234


def test_lo_heatmaps_match_a_float64_render_with_fixed_and_moving_cameras(workspace) -> None:  # noqa: F811
    """Every heatmap channel of a π_lo sample is the paper's formula in float64 around the goal
    keypoint projected by hand, per observation step and camera, also when one camera moves."""
    # (a size no other test caches: one checks that (24, 32) is not cached before it asks)
    pre = PreprocessConfig(cameras=("left", "right"), image_hw=(36, 48), patch_px=0, depth_cameras=())
    _, eps = split_episodes(workspace, "robot")
    ds = LoDataset(eps, pre, workspace, LoDataConfig(images=("heatmaps",)), progress=False)
    h, w = pre.image_hw
    xs, ys = np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)[:, None]
    for c in ds.cache:  # "right" on the gripper: a pose that changes every step
        drift = np.tile(np.eye(4), (c.num_steps, 1, 1))
        drift[:, :3, 3] = np.linspace(0, 0.05, c.num_steps)[:, None] * [1.0, -0.5, 0.2]
        c.poses["right"] = drift @ c.poses["right"]
    for i in range(1, len(ds), 9):
        item = ds[(i, i)]
        e, t = (int(x) for x in ds.samples[i])
        c, ep = ds.cache[e], ds.episodes[e]
        g = ep.next_subgoal(t)
        goal = ep.subgoal_keypoints[len(ep.subgoal_steps) - 1 if g is None else g]  # float64, the catalog's
        np.testing.assert_array_equal(item["goal"], goal.astype(np.float32))
        for a, s in enumerate([max(0, t - 1), t]):
            for b, cam in enumerate(pre.cameras):
                for ch in range(3):
                    u, v = pinhole(goal[ch], c.K[cam], c.poses[cam][s])
                    want = np.sqrt(np.hypot(xs - u, ys - v) / np.hypot(h, w))
                    np.testing.assert_allclose(item["heatmaps"][a, b, ch], want, rtol=3e-7, atol=1e-7)
    assert not np.array_equal(item["heatmaps"][0, 1], item["heatmaps"][1, 1])  # the moving camera moved


def test_lo_batch_format_and_padding(workspace) -> None:  # noqa: F811
    _, eps = split_episodes(workspace, "all")
    pre = PreprocessConfig(cameras=("left", "right"), image_hw=(48, 64), patch_px=0, depth_cameras=())
    ds = LoDataset(eps, pre, workspace, LoDataConfig(), progress=False)
    assert all(e.kind == "teleop" for e in ds.episodes)
    ep = ds.episodes[0]
    last = ep.num_steps - 2
    i = int(np.flatnonzero((ds.samples[:, 0] == 0) & (ds.samples[:, 1] == last))[0])
    item = ds[i]
    assert item["rgb"].shape == (2, 2, 3, 48, 64) and item["rgb"].dtype == np.float32
    assert item["heatmaps"].shape == (2, 2, 3, 48, 64) and 0 <= item["heatmaps"].min() <= item["heatmaps"].max() <= 1
    assert item["state"].shape == (2, 10) and item["instruction_emb"].shape == (384,)
    assert item["action"].shape == (16, 10) and item["action_is_pad"].shape == (16,)
    with EpisodeReader(ep.path) as r:
        actions = r.trajectory()["action"]
    np.testing.assert_allclose(item["action"][:2], actions[last:], atol=1e-6)
    assert item["action_is_pad"].tolist() == [False, False] + [True] * 14
    np.testing.assert_allclose(item["action"][2:], np.repeat(actions[-1:], 14, 0), atol=1e-6)
    stats = ds.stats()
    assert stats["action"]["min"].shape == (10,) and np.all(stats["action"]["max"] >= stats["action"]["min"])


def test_lo_refuses_a_split_without_robot_episodes(workspace) -> None:  # noqa: F811
    from ghost_logs.errors import TrainingError

    _, eps = split_episodes(workspace, "human")
    with pytest.raises(TrainingError, match="no robot episodes"):
        LoDataset(eps, PreprocessConfig(patch_px=0, depth_cameras=()), workspace, progress=False)


def test_frame_cache_matches_decoded_frames_and_is_reused(workspace, monkeypatch) -> None:  # noqa: F811
    _, eps = split_episodes(workspace, "robot")
    ep = eps[0]
    native = PreprocessConfig(image_hw=(48, 64), patch_px=16)
    root = Workspace(workspace).frame_cache_dir
    c = frame_cache.load_cached(root, ep.path, ep.sha256, native.image_hw, native.cameras)
    with EpisodeReader(ep.path) as r:  # at the native size the cache holds the decoded PNGs exactly
        for k in (0, 13, ep.num_steps - 1):
            s = r.step(k)
            assert np.array_equal(c.rgb["left"][k], s.color["left"])
            assert np.array_equal(c.depth_mm["right"][k], s.depth_mm["right"])

    def boom(*a, **k):
        raise AssertionError("the cache decoded the episode again")

    monkeypatch.setattr(frame_cache, "build_entry", boom)
    again = frame_cache.load_cached(root, ep.path, ep.sha256, native.image_hw, native.cameras)
    assert np.array_equal(np.asarray(again.rgb["left"]), np.asarray(c.rgb["left"]))
    # another size, or another content hash, is another entry
    with pytest.raises(AssertionError, match="decoded the episode again"):
        frame_cache.load_cached(root, ep.path, ep.sha256, (24, 32), native.cameras)
    with pytest.raises(AssertionError, match="decoded the episode again"):
        frame_cache.load_cached(root, ep.path, "0" * 64, native.image_hw, native.cameras)
    # an entry without its done marker (a crash mid-write) is never read
    d = frame_cache.entry_dir(root, ep.sha256, native.image_hw)
    shutil.copytree(d, d.parent / "copy")
    (d.parent / "copy" / "done.json").unlink()
    assert frame_cache.open_entry(d.parent / "copy", native.cameras) is None


def test_augmentations_keep_geometry_consistent(workspace) -> None:  # noqa: F811
    """The same key gives the same augmented sample; a crop changes pixels and patch points."""
    from training.augment import ImageAugConfig

    _, eps = split_episodes(workspace, "robot")
    aug = HiDataConfig(image_aug=ImageAugConfig(crop_p=1.0, jitter_p=1.0, grayscale_p=0.0, blur_p=0.0))
    ds = HiDataset(eps, TINY_PRE, workspace, aug, progress=False)
    a, b, plain = ds[(3, 123)], ds[(3, 123)], ds[3]
    assert np.array_equal(a["rgb"], b["rgb"]) and np.array_equal(a["patch_xyz"], b["patch_xyz"])
    assert not np.array_equal(a["rgb"], plain["rgb"])
    assert not np.allclose(a["patch_xyz"], plain["patch_xyz"])


def test_live_observation_path_gives_the_dataset_sample(workspace) -> None:  # noqa: F811
    """The rollout runner's path (reader step -> preprocess_observation -> hi_inputs / lo_inputs)
    reproduces the dataset's samples, which come from the frame cache."""
    from training.preprocess import gripper_state, hi_inputs, lo_inputs, preprocess_observation

    _, eps = split_episodes(workspace, "robot")
    hi = HiDataset(eps, TINY_PRE, workspace, HiDataConfig(), progress=False)
    lo_pre = PreprocessConfig(cameras=("left", "right"), image_hw=(24, 32), patch_px=0, depth_cameras=())
    lo = LoDataset(eps, lo_pre, workspace, LoDataConfig(), progress=False)
    i = 9
    e, t = (int(x) for x in hi.samples[i])
    ep = hi.episodes[e]
    with EpisodeReader(ep.path) as r:
        steps = [r.step(max(0, t - 1)), r.step(t)]
        cams = r.cameras
    live = [preprocess_observation(TINY_PRE, s.color, s.depth_mm, cams, s.camera_poses) for s in steps]
    sample = hi_inputs(TINY_PRE, *live[1], gripper_state(steps[1].keypoints), hi.instruction_emb[ep.instruction], 0)
    want = hi[i]
    for k in ("rgb", "patch_xyz", "patch_valid", "gripper", "instruction_emb"):
        np.testing.assert_allclose(sample[k], want[k], atol=1e-6, err_msg=k)
    j = int(np.flatnonzero((lo.samples[:, 0] == e) & (lo.samples[:, 1] == t))[0])
    live_lo = [preprocess_observation(lo_pre, s.color, s.depth_mm, cams, s.camera_poses) for s in steps]
    got = lo_inputs(lo_pre, live_lo, np.stack([gripper_state(s.keypoints) for s in steps]), lo[j]["goal"].astype(np.float64))
    for k in ("rgb", "heatmaps", "state"):
        np.testing.assert_allclose(got[k], lo[j][k], atol=1e-5, err_msg=k)


def test_datasets_build_only_the_keys_their_model_reads(workspace) -> None:  # noqa: F811
    """π_lo's CPU preset reads no RGB and DP no heatmaps: their samples hold none (and the random
    draws of a sample do not depend on which images were built)."""
    from tests.training.train_fixtures import TINY_LO
    from training.registry import DataRequest, get_method

    _, eps = split_episodes(workspace, "robot")
    req = DataRequest(eps, workspace, 5, False)
    items = {}
    for name in ("lo", "dp"):
        m = get_method(name)
        cfg = m.make_config("cpu", TINY_LO)
        train_ds, _ = m.datasets(cfg, req)
        item = train_ds[(3, 11)]
        assert set(m.keys(cfg)) <= set(item)
        items[name] = item
    assert "rgb" not in items["lo"] and "heatmaps" in items["lo"]
    assert "heatmaps" not in items["dp"] and "rgb" in items["dp"]
    pre = PreprocessConfig(cameras=("left", "right"), image_hw=TINY_PRE.image_hw, patch_px=0, depth_cameras=())
    train_eps = req.part("train")  # what the methods' training datasets are built from
    full = LoDataset(train_eps, pre, workspace, LoDataConfig(), progress=False)[(3, 11)]
    bare = LoDataset(train_eps, pre, workspace, LoDataConfig(images=()), progress=False)[(3, 11)]
    assert set(full) - set(bare) == {"rgb", "heatmaps"}
    for k in bare:
        np.testing.assert_array_equal(bare[k], full[k])
    np.testing.assert_array_equal(items["lo"]["heatmaps"], full["heatmaps"])
    np.testing.assert_array_equal(items["dp"]["rgb"], full["rgb"])


def test_a_cache_shard_decodes_only_its_share_of_the_episodes(workspace, tmp_path) -> None:  # noqa: F811
    _, eps = split_episodes(workspace, "all")
    pairs = [(e.path, e.sha256) for e in eps]
    built = frame_cache.fill_cache(tmp_path, pairs, (24, 32), TINY_PRE.cameras, frame_cache.CacheShard(1, 2))
    on_disk = {p.parent.parent.name for p in tmp_path.glob("*/*/done.json")}
    assert on_disk == {e.sha256[:24] for e in eps[1::2]} and sorted(built) == list(range(1, len(eps), 2))
    frame_cache.fill_cache(tmp_path, pairs, (24, 32), TINY_PRE.cameras, frame_cache.CacheShard(0, 2))
    assert {p.parent.parent.name for p in tmp_path.glob("*/*/done.json")} == {e.sha256[:24] for e in eps}
    with pytest.raises(frame_cache.TrainingError, match="rank 2"):
        frame_cache.CacheShard(2, 2)
