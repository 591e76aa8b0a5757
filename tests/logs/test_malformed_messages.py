"""Well-formed files (every CRC right) whose messages break the format's promises: the reader
raises only LogFormatError, naming the file, and check reports it."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter

from ghost_logs.errors import LogFormatError
from ghost_logs.log import messages as m
from ghost_logs.log.check import check_file
from ghost_logs.log.reader import EpisodeReader
from ghost_logs.log.ros import header, points_msg
from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode


def _rewrite(src, dst, change) -> None:
    """Copy ``src`` to ``dst`` message by message, passing each (topic, log time, data) through ``change``."""
    with open(src, "rb") as fi, open(dst, "wb") as fo:
        r = make_reader(fi)
        s = r.get_summary()
        w = McapWriter(fo, enable_data_crcs=True)
        w.start(profile="ros2", library="test")
        sids = {sid: w.register_schema(x.name, x.encoding, x.data) for sid, x in s.schemas.items()}
        cids = {cid: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id], c.metadata)
                for cid, c in s.channels.items()}
        for _, ch, msg in r.iter_messages():
            w.add_message(cids[ch.id], msg.log_time, change(ch.topic, msg.log_time, msg.data), msg.publish_time)
        for a in r.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for md in r.iter_metadata():
            w.add_metadata(md.name, md.metadata)
        w.finish()


@pytest.fixture
def src(tmp_path):
    return write_synthetic_episode(tmp_path / "src.mcap", num_steps=6, seed=0, cameras=default_cameras(16, 12))


def test_a_keypoints_message_without_four_points(tmp_path, src):
    with EpisodeReader(src) as r:
        t3 = int(r.step_times_ns[3])

    def three_points(topic, t, data):
        if topic != m.TOPIC_KEYPOINTS or t != t3:
            return data
        msg = m.deserialize(data, m.T_KEYPOINTS)
        bad = m.typestore().types[m.T_KEYPOINTS](
            header=header(t, "world"), embodiment=msg.embodiment, source=msg.source, names=msg.names[:3],
            points=points_msg(np.zeros((3, 3))), confidence=np.ones(3, np.float32),
            gripper_opening_m=msg.gripper_opening_m, gripper_closed=msg.gripper_closed)
        return m.serialize(bad, m.T_KEYPOINTS)

    dst = tmp_path / "kp.mcap"
    _rewrite(src, dst, three_points)
    with EpisodeReader(dst) as r:
        with pytest.raises(LogFormatError, match="3 points") as err:
            r.trajectory()
        assert str(dst) in str(err.value)
        with pytest.raises(LogFormatError, match=str(dst)):
            r.step(3)
        r.step(2)  # the other steps still read
    assert any("keypoints" in p for p in check_file(dst))


def test_undecodable_image_bytes(tmp_path, src):
    def garbage_png(topic, t, data):
        if topic != m.color_topic("left"):
            return data
        msg = m.deserialize(data, m.T_COMPRESSED_IMAGE)
        bad = m.typestore().types[m.T_COMPRESSED_IMAGE](header=msg.header, format="png",
                                                        data=np.frombuffer(b"\x89PNG not really", np.uint8))
        return m.serialize(bad, m.T_COMPRESSED_IMAGE)

    dst = tmp_path / "img.mcap"
    _rewrite(src, dst, garbage_png)
    with EpisodeReader(dst) as r, pytest.raises(LogFormatError, match="could not be decoded") as err:
        r.step(0)
    assert str(dst) in str(err.value)
    assert any("could not be decoded" in p for p in check_file(dst, deep=True))
