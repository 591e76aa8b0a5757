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
from ghost_logs.log.writer import EpisodeWriter, partial_files
from ghost_logs.testing.episodes import default_cameras
from tests.cli.parsers import default_sigint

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
                            stdout=subprocess.PIPE, text=True, env=env, preexec_fn=default_sigint)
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
    w = EpisodeWriter(path, info, cameras=cams, small_chunk_steps=2, chunk_size=4096).open()
    w._file.flush()
    w._mcap._Writer__stream = _FullDisk(w._file, 40_000)  # the stream the mcap writer writes to
    rng = np.random.default_rng(0)
    with pytest.raises(WriterError, match="No space left on device") as caught, w:
        for k in range(200):
            w.write_step(keypoints=np.full((4, 3), float(k)), gripper_opening_m=0.02,
                         color={c.name: rng.integers(0, 256, (24, 32, 3), dtype=np.uint8) for c in cams})
    assert "\n" not in str(caught.value) and "ghost logs recover" in str(caught.value)
    assert w.status == "unclosed" and not path.exists() and partial_files(path) == [w.kept_path]
    assert str(w.kept_path) in str(caught.value)
    n = recover(w.kept_path, tmp_path / "rec.mcap")
    assert n >= 2 and check_file(tmp_path / "rec.mcap") == []


def test_close_from_another_thread_waits_for_the_step_in_flight(tmp_path, info):
    """A recorder writing on a worker thread and interrupted in its main thread (the sim's layout)."""
    import threading

    path = tmp_path / "e.mcap"
    cams = default_cameras(32, 24)
    w = EpisodeWriter(path, info, cameras=cams, small_chunk_steps=3).open()
    rng = np.random.default_rng(0)
    stop = threading.Event()

    def record() -> None:
        k = 0
        while not stop.is_set():
            try:
                w.write_step(keypoints=np.full((4, 3), float(k)), gripper_opening_m=0.02,
                             color={c.name: rng.integers(0, 256, (24, 32, 3), dtype=np.uint8) for c in cams})
            except WriterError:  # closed under it: the recorder stops
                return
            k += 1

    worker = threading.Thread(target=record)
    worker.start()
    while w.num_steps < 20:
        time.sleep(0.005)
    w.abort("interrupted (Ctrl-C)")
    stop.set()
    worker.join(timeout=60)
    assert check_file(path) == []
    with EpisodeReader(path) as r:
        assert r.record.status == "incomplete" and r.num_steps >= 20
        np.testing.assert_array_equal(r.trajectory()["keypoints"][:, 0, 0], np.arange(r.num_steps, dtype=float))


def test_the_constructor_writes_nothing_and_steps_need_an_open_writer(tmp_path, info):
    path = tmp_path / "new" / "e.mcap"
    w = EpisodeWriter(path, info, cameras=default_cameras(32, 24))
    assert not path.parent.exists() and w.status == "new"
    with pytest.raises(WriterError, match="not open yet"):
        _step(w, 0)
    w.open()
    assert not path.exists() and len(partial_files(path)) == 1  # written under a temporary name
    _step(w, 0)
    assert w.finish() == path and partial_files(path) == [] and check_file(path) == []
    with pytest.raises(WriterError, match="has ended"):
        w.finish()
    with pytest.raises(WriterError, match="already opened"):
        w.open()


def test_finish_writes_outcome_and_extra_without_touching_the_callers_info(tmp_path, info):
    from ghost_logs.log.records import EpisodeOutcome

    info.extra["family"] = "mugs"
    before = dict(info.extra)
    path = tmp_path / "e.mcap"
    with EpisodeWriter(path, info) as w:
        _step(w, 0)
        info.extra["late"] = "ignored"  # the writer holds its own copy from construction on
        w.finish(EpisodeOutcome(success=True, steps_completed=2, steps_total=2, score=1.0),
                 extra={"lo_ms_per_step": "1.5"})
    with EpisodeReader(path) as r:
        assert r.record.outcome.success and r.record.outcome.steps_completed == 2
        assert r.record.info.extra == {**before, "lo_ms_per_step": "1.5"}
    assert info.extra == {**before, "late": "ignored"}


def test_an_abort_before_the_first_step_leaves_no_file(tmp_path, info):
    path = tmp_path / "e.mcap"
    with pytest.raises(RuntimeError, match="no GL"), EpisodeWriter(path, info, cameras=default_cameras(32, 24)):
        raise RuntimeError("no GL")
    assert list(tmp_path.iterdir()) == []  # neither the episode nor a temporary file: a rerun is free
    with EpisodeWriter(path, info) as w:
        _step(w, 0)
    assert check_file(path) == []


def test_a_second_writer_of_one_path_never_replaces_the_first(tmp_path, info):
    path = tmp_path / "e.mcap"
    first, second = EpisodeWriter(path, info).open(), EpisodeWriter(path, info).open()
    _step(first, 0)
    for k in range(2):
        _step(second, k)
    first.finish()
    with pytest.raises(WriterError, match="appeared while this episode was being written"):
        second.finish()
    with EpisodeReader(path) as r:
        assert r.num_steps == 1
    (kept,) = partial_files(path)
    with EpisodeReader(kept) as r:  # the second take is kept, complete, under its temporary name
        assert r.num_steps == 2 and r.record.status == "complete"
