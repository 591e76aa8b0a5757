"""The files open with other tools: mcap_ros2's decoder, rosbags, and Rerun's MCAP checker."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_types_from_msg, get_typestore
from rosbags.typesys.stores import Stores

from ghost_logs.log.records import GoalPrediction
from ghost_logs.testing.episodes import write_synthetic_episode

RERUN = Path(sys.executable).with_name("rerun")


@pytest.fixture
def rich_episode(tmp_path) -> Path:
    return write_synthetic_episode(tmp_path / "ep.mcap", num_steps=20, seed=4)


def test_every_message_decodes_with_mcap_ros2(rich_episode):
    path = rich_episode
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, _message, decoded in reader.iter_decoded_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/ee/keypoints":
                assert len(decoded.points) == 4 and decoded.header.frame_id == "world"
            if channel.topic == "/cameras/left/depth/image":
                assert decoded.encoding == "16UC1" and len(decoded.data) == decoded.height * decoded.step
    assert counts["/ee/keypoints"] == 20 and counts["/tf_static"] == 1


def test_every_message_decodes_with_rosbags_from_the_embedded_schemas(rich_episode):
    """rosbags reads the file as a ROS 2 bag; types come only from the schemas inside the file."""
    path = rich_episode
    n = 0
    with AnyReader([Path(path)]) as reader:
        store = get_typestore(Stores.EMPTY)
        for conn in reader.connections:
            store.register(get_types_from_msg(_first_definition(conn.msgdef.data), conn.msgtype) | _deps(conn.msgdef.data))
        for conn, _t, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            assert msg is not None
            n += 1
    assert n > 20 * 8


def _first_definition(text: str) -> str:
    return text.split("=" * 80)[0]


def _deps(text: str) -> dict:
    types: dict = {}
    for block in text.split("=" * 80)[1:]:
        head, _, body = block.strip().partition("\n")
        name = head.removeprefix("MSG: ").strip()
        pkg, _, leaf = name.partition("/")
        types |= get_types_from_msg(body, f"{pkg}/msg/{leaf}")
    return types


def test_goal_predictions_decode_with_mcap_ros2(tmp_path):
    import numpy as np

    from ghost_logs.log.records import EpisodeInfo
    from ghost_logs.log.writer import EpisodeWriter

    path = tmp_path / "rollout.mcap"
    info = EpisodeInfo(kind="rollout", embodiment="aloha-right", task="mug-in-bin", policy="ghost", checkpoint="c1")
    with EpisodeWriter(path, info) as w:
        w.write_step(keypoints=np.zeros((4, 3)), gripper_opening_m=0.0)
        w.write_goal_prediction(GoalPrediction(step=0, subgoal_index=0, weights=np.array([1.0]),
                                               means=np.zeros((1, 4, 3)), sampled=np.zeros((4, 3))))
    with open(path, "rb") as f:
        decoded = [d for _, c, _, d in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
                   if c.topic == "/policy/goal"]
    assert len(decoded) == 1 and len(decoded[0].means) == 4


def test_rerun_mcap_check_reports_no_issue(rich_episode):
    path = rich_episode
    out = subprocess.run([str(RERUN), "mcap", "check", "--full", str(path)], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "RERUN_ANALYTICS": "false"})
    assert out.returncode == 0, out.stdout + out.stderr
    rows = [line for line in out.stdout.splitlines() if line.strip().startswith(("ok ", "warn", "error", "fail"))]
    assert rows, out.stdout
    assert all(line.split()[0] == "ok" for line in rows), out.stdout
