"""Import real data into platform episodes: ROS bags, ALOHA/ACT HDF5 files, human RGB-D video folders.

Each importer checks its whole input before writing and leaves no file behind on failure; see
``docs/ingest.md`` for the input formats. Imports ``ghost_logs.log`` (the writer),
``ghost_logs.robots`` (arm models) and the shared bottom modules; never the catalog or the CLI.
"""

from __future__ import annotations

from ghost_logs.ingest.aloha_hdf5 import ALOHA_JOINT_NAMES, ingest_aloha_hdf5
from ghost_logs.ingest.human_video import ingest_human_video
from ghost_logs.ingest.mapping import RosbagMapping, load_mapping, parse_mapping
from ghost_logs.ingest.rosbag import ingest_rosbag

__all__ = [
    "ALOHA_JOINT_NAMES", "RosbagMapping", "ingest_aloha_hdf5", "ingest_human_video", "ingest_rosbag",
    "load_mapping", "parse_mapping",
]
