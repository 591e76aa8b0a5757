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
