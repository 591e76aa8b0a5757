"""Nothing recorded is deleted by an error: an interrupted or failing writer leaves a valid
incomplete episode (its steps so far, the failure in the record); only ``discard`` deletes."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ghost_logs.errors import WriterError
from ghost_logs.log.check import check_file
from ghost_logs.log.reader import EpisodeReader
from ghost_logs.log.recover import recover
from ghost_logs.log.writer import EpisodeWriter
from ghost_logs.testing.episodes import default_cameras

HERE = Path(__file__).parent


def _step(w: EpisodeWriter, k: int) -> None:
    w.write_step(keypoints=np.full((4, 3), 0.01 * k), gripper_opening_m=0.02)


def test_refused_write_step_closes_an_incomplete_episode_with_the_reason(tmp_path, info):
    path = tmp_path / "e.mcap"
    with pytest.raises(WriterError, match="expected 4 keypoints"), EpisodeWriter(path, info) as w:
        for k in range(3):
            _step(w, k)
        w.write_step(keypoints=np.zeros((3, 3)), gripper_opening_m=0.0)
    assert check_file(path) == []
    with EpisodeReader(path) as r:
        assert r.record.status == "incomplete" and r.num_steps == 3
        assert "expected 4 keypoints" in r.record.outcome.failure_reason
        np.testing.assert_array_equal(r.trajectory()["keypoints"][2], np.full((4, 3), 0.02))


def test_keyboard_interrupt_keeps_the_steps_and_says_so(tmp_path, info):
    path = tmp_path / "e.mcap"
    with pytest.raises(KeyboardInterrupt) as caught, EpisodeWriter(path, info, small_chunk_steps=4) as w:
        for k in range(6):
            _step(w, k)
        raise KeyboardInterrupt
    assert any(str(path) in note for note in caught.value.__notes__)
    with EpisodeReader(path) as r:
        assert r.record.status == "incomplete" and r.num_steps == 6
        assert "interrupted" in r.record.outcome.failure_reason


@pytest.mark.parametrize("delay_s", [0.3, 0.7, 1.1])
def test_sigint_at_a_random_moment_leaves_a_valid_incomplete_episode(tmp_path, delay_s):
    """A real Ctrl-C (SIGINT) to a recording process, at a moment we do not choose within the step."""
    path = tmp_path / "live.mcap"
    env = {**os.environ, "PYTHONPATH": str(HERE.parent.parent)}
    proc = subprocess.Popen([sys.executable, str(HERE / "interrupt_writer.py"), str(path)],
                            stdout=subprocess.PIPE, text=True, env=env)
    assert proc.stdout is not None
    proc.stdout.readline()  # one step is written: the writer is open
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    rest = proc.stdout.read().split()
    proc.wait(timeout=60)
    printed = int(rest[-1]) if rest else 1
    assert proc.returncode != 0
    assert check_file(path) == []
    with EpisodeReader(path) as r:
        assert r.record.status == "incomplete"
        # every step the recorder finished is kept; at most the one in flight (not yet printed) more
        assert printed <= r.num_steps <= printed + 1
        kp = r.trajectory()["keypoints"]
        np.testing.assert_array_equal(kp[:, 0, 0], np.arange(r.num_steps, dtype=float))


class _FullDisk:
    """A file object that fails like a full disk after ``budget`` bytes."""

    def __init__(self, raw, budget: int) -> None:
        self._raw, self._budget = raw, budget

    def write(self, data: bytes) -> int:
        if self._budget < len(data):
            raise OSError(errno.ENOSPC, "No space left on device")
        self._budget -= len(data)
        return self._raw.write(data)

    def __getattr__(self, name: str):
        return getattr(self._raw, name)


def test_full_disk_is_one_clear_error_and_the_recording_stays_recoverable(tmp_path, info):
    path = tmp_path / "e.mcap"
    cams = default_cameras(32, 24)
    w = EpisodeWriter(path, info, cameras=cams, small_chunk_steps=2, chunk_size=4096)
    w._file.flush()
    w._mcap._Writer__stream = _FullDisk(w._file, 40_000)  # the stream the mcap writer writes to
    rng = np.random.default_rng(0)
    with pytest.raises(WriterError, match="No space left on device") as caught, w:
        for k in range(200):
            w.write_step(keypoints=np.full((4, 3), float(k)), gripper_opening_m=0.02,
                         color={c.name: rng.integers(0, 256, (24, 32, 3), dtype=np.uint8) for c in cams})
    assert "\n" not in str(caught.value) and "ghost logs recover" in str(caught.value)
    assert w.status == "unclosed" and path.exists()
    n = recover(path, tmp_path / "rec.mcap")
    assert n >= 2 and check_file(tmp_path / "rec.mcap") == []
