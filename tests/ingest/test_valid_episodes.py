"""Every importer's output passes the platform's own validator, deep (every image decoded)."""

from __future__ import annotations

import yaml

from ghost_logs.ingest import ingest_aloha_hdf5, ingest_human_video, ingest_rosbag
from ghost_logs.log.check import check_file
from tests.ingest.bags import BagSpec, mapping_dict, write_bag
from tests.ingest.test_aloha_hdf5 import write_calib, write_h5
from tests.ingest.test_human_video import make_demo


def test_imported_episodes_pass_ghost_logs_check(tmp_path):
    bag = write_bag(tmp_path / "b.bag", BagSpec(duration_s=0.5, ros2=False, color="png"))
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(mapping_dict()))
    paths = ingest_rosbag(bag, tmp_path / "m.yaml", tmp_path / "ws", progress=False)
    paths += ingest_aloha_hdf5([write_h5(tmp_path / "a.hdf5")], write_calib(tmp_path), "mug-in-bin", tmp_path / "ws",
                               progress=False)
    paths.append(ingest_human_video(make_demo(tmp_path / "h"), tmp_path / "ws", progress=False))
    assert len(paths) == 3
    for p in paths:
        assert check_file(p, deep=True) == [], p


def test_camera_poses_as_4x4_or_translation_and_quaternion_in_every_importer(tmp_path):
    """All three importers take a camera pose either way: a 180 degree turn about x is
    quaternion_xyzw [1, 0, 0, 0], the 4x4 diag(1, -1, -1) rotation the tests' 4x4 calibrations use."""
    import numpy as np

    from ghost_logs.log.reader import EpisodeReader

    quat = {"translation": [0.0, 0.2, 0.9], "quaternion_xyzw": [1.0, 0.0, 0.0, 0.0]}
    want = np.array([[1, 0, 0, 0.0], [0, -1, 0, 0.2], [0, 0, -1, 0.9], [0, 0, 0, 1]])
    cal = yaml.safe_load(write_calib(tmp_path).read_text())
    cal["cameras"]["cam_high"]["T_world_optical"] = quat
    (tmp_path / "q.yaml").write_text(yaml.safe_dump(cal))
    a = ingest_aloha_hdf5([write_h5(tmp_path / "a.hdf5")], tmp_path / "q.yaml", "t", tmp_path / "ws", progress=False)[0]
    demo = make_demo(tmp_path / "h")
    hcal = yaml.safe_load((demo / "calibration.yaml").read_text())
    hcal["cameras"]["front"]["T_world_optical"] = quat
    (demo / "calibration.yaml").write_text(yaml.safe_dump(hcal))
    h = ingest_human_video(demo, tmp_path / "ws", progress=False)
    bag = write_bag(tmp_path / "b.bag", BagSpec(duration_s=0.3, ros2=False, color="png"))
    cams = {"left": {"color": "/left/color", "camera_info": "/left/camera_info", "calibration": {"T_world_optical": quat}}}
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(mapping_dict(cameras=cams)))
    r = ingest_rosbag(bag, tmp_path / "m.yaml", tmp_path / "ws", progress=False)[0]
    for path, cam in ((a, "cam_high"), (h, "front"), (r, "left")):
        with EpisodeReader(path) as rd:
            np.testing.assert_allclose(rd.cameras[cam].T_world_optical, want, atol=1e-12)
