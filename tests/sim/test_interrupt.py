"""Ctrl-C during recording keeps every finished episode, keeps the one in progress as an
incomplete episode with its steps so far, and says what it kept."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ghost_logs.cli.main import main
from ghost_logs.log.reader import EpisodeReader
from ghost_logs.log.writer import partial_files
from ghost_logs.workspace import Workspace
from sim import env as sim_env
from sim.config import EpisodeConfig
from sim.model import SceneConfig
from sim.record import RecordingInterrupted, RecordJob, episode_seeds, record_episodes
from tests.cli.parsers import default_sigint

ROOT = Path(__file__).resolve().parents[2]
TINY = EpisodeConfig(scene=SceneConfig(width=32, height=32))


@pytest.fixture
def interrupt_second_episode(monkeypatch: pytest.MonkeyPatch) -> int:
    """Ctrl-C at step 20 of the second episode of `--seed 3`."""
    second = episode_seeds(3, 3)[1]
    step = sim_env.SimEnv.step

    def step_or_interrupt(self, action):  # noqa: ANN001, ANN202
        if self.seed == second and self.step_index == 20:
            raise KeyboardInterrupt
        return step(self, action)

    monkeypatch.setattr(sim_env.SimEnv, "step", step_or_interrupt)
    return 20


def test_ctrl_c_keeps_finished_and_in_progress_episodes(tmp_path: Path, interrupt_second_episode: int) -> None:
    with pytest.raises(RecordingInterrupted) as stop:
        record_episodes(RecordJob("mug-in-bin", "robot", 3, 3, tmp_path, config=TINY), progress=False)
    files = sorted(Workspace(tmp_path).episodes_dir.glob("*.mcap"))
    assert len(files) == 2  # the third never started
    first, second = files
    assert stop.value.finished == [first] and stop.value.incomplete == [second]
    with EpisodeReader(first) as r:
        assert r.record.status == "complete" and r.record.outcome.success
    with EpisodeReader(second) as r:
        assert r.record.status == "incomplete"
        assert r.num_steps == interrupt_second_episode + 1  # every observed step up to the interrupt
        assert "Ctrl-C" in r.record.outcome.failure_reason
        r.step(interrupt_second_episode)  # the last kept step reads back whole


def test_the_command_says_what_it_kept(tmp_path: Path, interrupt_second_episode: int,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["sim", "record", "--task", "mug-in-bin", "--episodes", "3", "--seed", "3", "--workspace",
               str(tmp_path), "--width", "32", "--height", "32", "-q"])
    out = capsys.readouterr().out
    assert rc == 130
    assert "kept 1 finished episode(s)" in out and "incomplete (the steps recorded so far)" in out
    assert "mug-in-bin_robot_s3_0001.mcap" in out


@pytest.mark.slow
def test_a_real_sigint_to_the_command(tmp_path: Path) -> None:
    cmd = [sys.executable, "-c", "import sys; from ghost_logs.cli.main import main; sys.exit(main(sys.argv[1:]))",
           "sim", "record", "--task", "plate-in-bin", "--episodes", "4", "--seed", "1", "--workspace", str(tmp_path),
           "--width", "32", "--height", "32", "-q"]
    proc = subprocess.Popen(cmd, env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE, text=True,
                            preexec_fn=default_sigint)
    second = Workspace(tmp_path).episodes_dir / "plate-in-bin_robot_s1_0001.mcap"
    deadline = time.monotonic() + 240
    while not partial_files(second) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)  # the second episode is being written (under its temporary name)
    time.sleep(0.5)  # some steps into the second episode
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, out
    assert "kept 1 finished episode(s)" in out
    with EpisodeReader(Workspace(tmp_path).episodes_dir / "plate-in-bin_robot_s1_0000.mcap") as r:
        assert r.record.status == "complete"
    with EpisodeReader(second) as r:
        assert r.record.status == "incomplete"
    assert not (Workspace(tmp_path).episodes_dir / "plate-in-bin_robot_s1_0002.mcap").exists()


@pytest.mark.slow
def test_ctrl_c_to_a_worker_pool_stops_it_and_keeps_what_ran(tmp_path: Path) -> None:
    """A terminal's Ctrl-C reaches the whole process group: workers close their episodes as
    incomplete and start no queued one; the parent reports exactly what is on disk."""
    cmd = [sys.executable, "-c", "import sys; from ghost_logs.cli.main import main; sys.exit(main(sys.argv[1:]))",
           "sim", "record", "--task", "plate-in-bin", "--episodes", "6", "--workers", "2", "--seed", "1",
           "-w", str(tmp_path), "--width", "32", "--height", "32", "-q"]
    proc = subprocess.Popen(cmd, env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=default_sigint)
    episodes = Workspace(tmp_path).episodes_dir
    deadline = time.monotonic() + 300
    # an episode's file takes its name when it ends: count the ones being written (hidden temporary
    # files) too, and interrupt once the third has started, with more still queued
    while (not episodes.exists() or len(list(episodes.glob("*.mcap"))) + len(list(episodes.glob(".*.partial"))) < 3) \
            and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.5)  # some steps into it: an episode interrupted before its first step leaves no file
    os.killpg(proc.pid, signal.SIGINT)
    out, _ = proc.communicate(timeout=180)
    assert proc.returncode == 130, out
    status = {}
    for f in sorted(episodes.glob("*.mcap")):
        with EpisodeReader(f) as r:
            status[f.name] = r.record.status
    complete = [n for n, s in status.items() if s == "complete"]
    incomplete = [n for n, s in status.items() if s == "incomplete"]
    assert len(status) < 6 and incomplete  # stopped: not every episode was started
    assert f"kept {len(complete)} finished episode(s)" in out
    assert all(n in out for n in incomplete)
