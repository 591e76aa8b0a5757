"""`ghost doctor --fix trim`: a new episode without the idle head and tail; the original stays."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from ghost_logs.cli.main import main
from ghost_logs.doctor.run import doctor_episode
from ghost_logs.log.reader import EpisodeReader
from tests.doctor.builders import EpisodeSpec, write


def _idle(pos: np.ndarray, opening: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    def hold(x: np.ndarray) -> np.ndarray:
        return np.concatenate([np.repeat(x[:1], 60, axis=0), x, np.repeat(x[-1:], 50, axis=0)])
    return hold(pos), hold(opening)


def test_fix_trim_writes_a_new_episode(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = write(tmp_path / "idle.mcap", EpisodeSpec(positions=_idle, with_images=True))
    before = hashlib.sha256(src.read_bytes()).hexdigest()
    assert main(["doctor", str(src), "--fix", "trim", "--fail-on", "warn"]) == 1  # ROB005 on the original
    out = tmp_path / "idle.trim60-119.mcap"
    assert out.is_file() and str(out) in capsys.readouterr().err
    assert hashlib.sha256(src.read_bytes()).hexdigest() == before
    with EpisodeReader(src) as a, EpisodeReader(out) as b:
        assert b.num_steps == 60 and np.array_equal(b.step_times_ns, a.step_times_ns[60:120])
        assert b.record.episode_id != a.record.episode_id
        assert b.record.info.extra["trimmed_from"] == f"{a.record.episode_id}:60-119"
        ta, tb = a.trajectory(), b.trajectory()
        assert np.array_equal(tb["keypoints"], ta["keypoints"][60:120])
        assert np.array_equal(tb["action"], ta["action"][60:120])
        sa, sb = a.step(75), b.step(15)
        for cam in sa.color:  # PNG cameras stay lossless
            assert np.array_equal(sa.color[cam], sb.color[cam]) and np.array_equal(sa.depth_mm[cam], sb.depth_mm[cam])
        assert [(s.label, s.step) for s in b.subgoals()] == [(s.label, s.step - 60) for s in a.subgoals()
                                                            if 60 <= s.step <= 119]
    assert not [f for f in doctor_episode(out).findings if f.severity != "info"]
    # again: the copy exists, so it is refused on one line and nothing is overwritten
    assert main(["doctor", str(src), "--fix", "trim"]) == 2
    assert "already exists" in capsys.readouterr().err


def test_a_remote_copy_built_aside_leaves_no_temp_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """What a remote trim and `logs view` of a URL write through (storage.build_and_publish): a
    failed build leaves nothing, a failed upload keeps the local file its error names."""
    import tempfile

    from ghost_logs import storage

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))

    def broken(local: Path) -> None:
        local.write_bytes(b"half")
        raise ValueError("the copy failed")

    with pytest.raises(ValueError, match="the copy failed"):
        storage.build_and_publish("memory://ghost-test/ep.trim0-1.mcap", broken)
    assert not list(tmp_path.iterdir())
    storage.build_and_publish("memory://ghost-test/ep.trim0-1.mcap", lambda p: p.write_bytes(b"whole"))
    assert not list(tmp_path.iterdir()) and storage.read_small("memory://ghost-test/ep.trim0-1.mcap", 10) == b"whole"

    def drop(_local, url, *_a, **_k):
        raise storage.failure(url, "uploading", OSError("reset"))

    monkeypatch.setattr(storage, "_put", drop)
    with pytest.raises(storage.StorageError, match="the local copy is kept at") as e:
        storage.build_and_publish("memory://ghost-test/other.mcap", lambda p: p.write_bytes(b"kept"))
    assert Path(str(e.value).rsplit("kept at ", 1)[1]).read_bytes() == b"kept"
