"""The index under damage and disorder: corrupt copies, shared ids, files vanishing mid-run,
leftovers of killed runs, dangling symlinks and unreadable files."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from mcap.reader import make_reader

import ghost_logs.catalog.indexer as indexer
import ghost_logs.catalog.scan as scan_mod
from ghost_logs.catalog.catalog import Catalog
from ghost_logs.catalog.indexer import index_workspace
from ghost_logs.catalog.steps import steps_dir
from ghost_logs.cli.main import main
from ghost_logs.log.recover import recover
from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode
from ghost_logs.workspace import Workspace


def _workspace(root: Path, n: int = 5) -> Path:
    Workspace(root).episodes_dir.mkdir(parents=True)
    for i in range(n):
        write_synthetic_episode(Workspace(root).episodes_dir / f"ep{i}.mcap", num_steps=12, seed=i,
                                cameras=default_cameras(16, 12), chunk_size=2048, small_chunk_steps=4)
    return root


def _image_chunk(path: Path) -> tuple[int, int]:
    """(offset, length) of a chunk holding images only: the indexer's reader never opens it."""
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    kp = {cid for cid, ch in s.channels.items() if not ch.topic.startswith("/cameras/")}
    chunk = next(c for c in s.chunk_indexes if c.message_index_offsets and not kp & set(c.message_index_offsets))
    return chunk.chunk_start_offset, chunk.chunk_length


def _corrupt_copy(src: Path, dst: Path) -> None:
    data = bytearray(src.read_bytes())
    off, length = _image_chunk(src)
    data[off + length - 20] ^= 0x40  # one bit inside an image chunk's payload
    dst.write_bytes(bytes(data))


@pytest.mark.parametrize("first_run_has_copies", [True, False])
def test_corrupt_copies_never_displace_the_valid_files(tmp_path, first_run_has_copies):
    ws = _workspace(tmp_path / "ws")
    if not first_run_has_copies:
        index_workspace(ws)
    for i in range(5):  # damaged copies whose names sort first
        _corrupt_copy(Workspace(ws).episodes_dir / f"ep{i}.mcap", Workspace(ws).episodes_dir / f"a-corrupt-{i}.mcap")
    report = index_workspace(ws)
    assert sorted(p for p, _ in report.invalid) == [f"episodes/a-corrupt-{i}.mcap" for i in range(5)]
    assert all("CRC" in reason for _, reason in report.invalid)
    with Catalog(ws) as cat:
        ok = cat.episodes("status = 'ok'")
        assert sorted(ok["path"].to_list()) == [f"episodes/ep{i}.mcap" for i in range(5)]
        bad = cat.episodes("status = 'invalid'")
        assert bad["duplicate_of"].null_count() == 5  # they never claimed the ids


def test_the_complete_copy_wins_over_an_incomplete_one_whichever_came_first(tmp_path):
    ws = _workspace(tmp_path / "ws", n=1)
    original = Workspace(ws).episodes_dir / "ep0.mcap"
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(original.read_bytes()[:-300])
    recover(torn, Workspace(ws).episodes_dir / "a-recovered.mcap")  # same episode id, incomplete, sorts first
    moved = tmp_path / "ep0.mcap"
    shutil.move(original, moved)
    index_workspace(ws)  # only the incomplete copy: it owns the id
    shutil.move(moved, original)
    report = index_workspace(ws)
    assert [p for p, _ in report.invalid] == ["episodes/a-recovered.mcap"]
    with Catalog(ws) as cat:
        rows = {r["path"]: r for r in cat.episodes().iter_rows(named=True)}
        assert rows["episodes/ep0.mcap"]["status"] == "ok"
        assert rows["episodes/a-recovered.mcap"]["duplicate_of"] == "episodes/ep0.mcap"
        eid = rows["episodes/ep0.mcap"]["episode_id"]
        assert cat.steps("episode_id = $e", {"e": eid}).height == 12  # the winner's steps, once


def test_a_file_vanishing_during_the_run_is_skipped_and_reported(tmp_path, monkeypatch):
    ws = _workspace(tmp_path / "ws")
    listed = scan_mod._entries

    def listing_then_delete(folder):
        entries = listed(folder)
        (Workspace(ws).episodes_dir / "ep1.mcap").unlink(missing_ok=True)  # deleted between the listing and the stat
        return entries

    real_read = indexer.read_episode_rows

    def read_after_delete(fs, now=None):
        if fs.key == "episodes/ep3.mcap":
            fs.path.unlink()  # deleted between the hash and the read
        return real_read(fs, now)

    monkeypatch.setattr(scan_mod, "_entries", listing_then_delete)
    monkeypatch.setattr(indexer, "read_episode_rows", read_after_delete)
    report = index_workspace(ws)
    assert sorted(report.vanished) == ["episodes/ep1.mcap", "episodes/ep3.mcap"]
    assert "2 vanished" in report.summary()
    with Catalog(ws) as cat:
        assert sorted(cat.episodes()["path"].to_list()) == ["episodes/ep0.mcap", "episodes/ep2.mcap",
                                                            "episodes/ep4.mcap"]


def test_leftovers_of_killed_runs_are_collected(tmp_path):
    ws = _workspace(tmp_path / "ws", n=2)
    index_workspace(ws)
    live = sorted(p.name for p in steps_dir(Workspace(ws).catalog_path).iterdir())
    leftovers = [ws / ".catalog.duckdb.tmp-999-deadbeef", ws / ".catalog.duckdb.tmp-999-deadbeef.wal",
                 steps_dir(Workspace(ws).catalog_path) / "steps-000042-0badf00d.duckdb",
                 steps_dir(Workspace(ws).catalog_path) / "steps-000042-0badf00d.duckdb.wal"]
    for p in leftovers:
        p.write_bytes(os.urandom(4096))
    report = index_workspace(ws)  # nothing changed, but the leftovers go
    assert not any(p.exists() for p in leftovers) and len(report.collected) == 4
    assert sorted(p.name for p in steps_dir(Workspace(ws).catalog_path).iterdir()) == live
    with Catalog(ws) as cat:
        assert cat.steps().height == 24


def test_dangling_symlinks_and_unreadable_files_are_reported_never_fatal(tmp_path, monkeypatch, capsys):
    ws = _workspace(tmp_path / "ws", n=3)
    (Workspace(ws).episodes_dir / "gone.mcap").symlink_to(tmp_path / "nowhere.mcap")
    real = indexer.file_digest

    def unreadable(path):
        if path.name == "ep2.mcap":
            raise PermissionError(13, "Permission denied", str(path))
        return real(path)

    monkeypatch.setattr(indexer, "file_digest", unreadable)
    assert main(["index", "--workspace", str(ws)]) == 0
    out = capsys.readouterr().out
    assert "SKIPPED episodes/gone.mcap: dangling symlink to" in out
    assert "INVALID episodes/ep2.mcap" in out and "Permission denied" in out
    with Catalog(ws) as cat:
        assert cat.episodes("status = 'ok'").height == 2


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their permissions")
def test_a_file_without_read_permission_is_invalid_with_the_reason(tmp_path):
    ws = _workspace(tmp_path / "ws", n=2)
    os.chmod(Workspace(ws).episodes_dir / "ep1.mcap", 0)
    report = index_workspace(ws)
    assert [p for p, _ in report.invalid] == ["episodes/ep1.mcap"]
    assert "ermission" in report.invalid[0][1]
