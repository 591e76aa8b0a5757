from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ghost_logs import EpisodeReader, LogFormatError
from ghost_logs.check import check_file
from ghost_logs.cli import main
from ghost_logs.recover import recover


def test_sigkill_mid_episode_then_recover(tmp_path, capsys):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, str(Path(__file__).with_name("crash_writer.py")), str(path)],
                            stdout=subprocess.PIPE, text=True, cwd=Path(__file__).parents[2])
    flushed = 0
    try:
        for line in proc.stdout:
            flushed = int(line)
            if flushed >= 40:
                break
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL and flushed >= 40

    with pytest.raises(LogFormatError, match="ghost logs recover"):
        EpisodeReader(path)
    assert check_file(path)  # the torn file is not valid as it is

    out = tmp_path / "recovered.mcap"
    assert main(["logs", "recover", str(path), str(out)]) == 0
    assert check_file(out) == []
    with EpisodeReader(out) as r:
        assert r.record.status == "incomplete"
        assert r.num_steps >= flushed  # every step up to the last flushed chunk
        for k in (0, flushed - 1, r.num_steps - 1):
            s = r.step(k)
            np.testing.assert_array_equal(s.keypoints, np.full((4, 3), float(k)))
            assert s.depth_mm["left"][0, 0] == k and s.color["right"].shape == (48, 64, 3)
    assert "recovered" in capsys.readouterr().out


def test_recover_refuses_a_complete_file(tmp_path, episode):
    with pytest.raises(LogFormatError, match="nothing to recover"):
        recover(episode, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


def test_recover_refuses_garbage(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(os.urandom(1000))
    with pytest.raises(LogFormatError, match="not an MCAP file"):
        recover(bad, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()
