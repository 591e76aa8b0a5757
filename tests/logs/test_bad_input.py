"""Broken files given to `info`, `check` and the reader: one clear line each, never a traceback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.writer import Writer

from ghost_logs import EpisodeReader, LogFormatError


def _make_inputs(tmp: Path, episode: Path) -> dict[str, tuple[Path, str]]:
    data = episode.read_bytes()
    truncated = tmp / "truncated.mcap"
    truncated.write_bytes(data[: len(data) // 2])
    tail_cut = tmp / "tail_cut.mcap"
    tail_cut.write_bytes(data[:-20])
    head_only = tmp / "head_only.mcap"  # cut inside the first records: not even the start record survives
    head_only.write_bytes(data[:40])
    empty = tmp / "empty.mcap"
    empty.write_bytes(b"")
    rnd = tmp / "random.mcap"
    rnd.write_bytes(os.urandom(4096))
    foreign = tmp / "foreign.mcap"
    with open(foreign, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="someone else")
        sid = w.register_schema("raw", "jsonschema", b"{}")
        cid = w.register_channel("/x", "json", sid)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()
    return {
        "truncated": (truncated, "never closed"),
        "tail_cut": (tail_cut, "never closed"),
        "head_only": (head_only, "truncated or its writer was killed"),
        "empty": (empty, "empty"),
        "random": (rnd, "not an MCAP file"),
        "foreign": (foreign, "not a GHOST episode"),
        "missing": (tmp / "nope.mcap", "no such file"),
        "directory": (tmp, "is a directory"),
    }


@pytest.fixture
def bad_inputs(tmp_path, episode):
    d = tmp_path / "bad"
    d.mkdir()
    return _make_inputs(d, episode)


@pytest.mark.parametrize("name", ["truncated", "tail_cut", "head_only", "empty", "random", "foreign", "missing", "directory"])
def test_reader_raises_one_clear_error(bad_inputs, name):
    path, message = bad_inputs[name]
    with pytest.raises(LogFormatError, match=message) as err:
        EpisodeReader(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("command", ["info", "check"])
def test_cli_prints_one_line_and_no_traceback(bad_inputs, command):
    for name, (path, message) in bad_inputs.items():
        if command == "check" and name == "directory":
            continue  # `logs check FOLDER` checks the files in it (tests/catalog/test_cli.py)
        out = subprocess.run([sys.executable, "-m", "ghost_logs.cli.main", "logs", command, str(path)],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode != 0, name
        text = out.stdout + out.stderr
        assert "Traceback" not in text, text
        problem_lines = [line for line in text.splitlines() if message in line]
        assert len(problem_lines) == 1, (name, text)


def test_check_names_a_camera_without_calibration(tmp_path):
    """A file carrying images from a camera with no camera_info is invalid, and check says which."""
    import numpy as np
    from mcap.writer import Writer as McapWriter

    from ghost_logs.log import messages as m
    from ghost_logs.log.check import check_file
    from ghost_logs.log.writer import header
    from ghost_logs.testing.episodes import write_synthetic_episode

    src = write_synthetic_episode(tmp_path / "src.mcap", num_steps=3, seed=0)
    # Re-write the file with one extra image stream, for a camera `wrist` that has no calibration.
    from mcap.reader import make_reader

    dst = tmp_path / "uncalibrated.mcap"
    with open(src, "rb") as fi, open(dst, "wb") as fo:
        r = make_reader(fi)
        summary = r.get_summary()
        w = McapWriter(fo)
        w.start(profile="ros2", library="test")
        sids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        cids = {cid: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id], c.metadata)
                for cid, c in summary.channels.items()}
        img_sid = next(s for s, sc in summary.schemas.items() if sc.name == m.T_COMPRESSED_IMAGE)
        wrist = w.register_channel(m.color_topic("wrist"), "cdr", sids[img_sid])
        for _, ch, msg in r.iter_messages():
            w.add_message(cids[ch.id], msg.log_time, msg.data, msg.publish_time)
            if ch.topic == m.color_topic("left"):
                im = m.typestore().types[m.T_COMPRESSED_IMAGE](header=header(msg.log_time, "wrist_optical"),
                                                               format="png", data=np.frombuffer(msg.data[:0], np.uint8))
                w.add_message(wrist, msg.log_time, m.serialize(im, m.T_COMPRESSED_IMAGE), msg.log_time)
        for a in r.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for md in r.iter_metadata():
            w.add_metadata(md.name, md.metadata)
        w.finish()
    problems = check_file(dst)
    assert "camera `wrist` has images but no camera_info" in problems
    assert check_file(src) == []
