"""The no-change check of ``ghost index`` (ghost_logs.catalog.index_state): an unchanged workspace
is re-indexed without DuckDB, and every change — to an episode (down to its mtime's nanoseconds),
to the catalog by another writer — still takes the full path."""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path

import duckdb
import pytest

import ghost_logs.catalog.indexer as indexer
from ghost_logs.catalog import index_state
from ghost_logs.catalog.catalog import Catalog
from ghost_logs.catalog.indexer import index_workspace
from ghost_logs.workspace import Workspace


def _no_duckdb(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_a, **_k):
        raise AssertionError("the full path ran")

    monkeypatch.setattr(indexer, "_known_state", refuse)


def _catalog_mtime_ns(ws, key: str) -> int:
    with Catalog(ws) as cat:
        return int(cat.episodes("path = $p", {"p": key})["mtime_ns"][0])


def test_an_edit_within_the_same_second_is_seen(ws, monkeypatch) -> None:
    index_workspace(ws)
    files = sorted(Workspace(ws).episodes_dir.glob("*.mcap"))
    with monkeypatch.context() as m:
        _no_duckdb(m)
        report = index_workspace(ws)  # unchanged: answered from the state file
        assert not report.wrote and report.unchanged == len(files)
    p, key = files[2], f"episodes/{files[2].name}"
    st = p.stat()
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size, other content ...
    p.write_bytes(bytes(data))
    sec, ns = divmod(st.st_mtime_ns, 1_000_000_000)
    new_mtime = sec * 1_000_000_000 + (ns + 1) % 1_000_000_000  # ... and the same mtime second
    os.utime(p, ns=(st.st_atime_ns, new_mtime))
    assert p.stat().st_size == st.st_size and p.stat().st_mtime_ns // 10**9 == sec
    report = index_workspace(ws)
    assert report.hashed == 1 and report.updated == [key] and report.wrote
    assert _catalog_mtime_ns(ws, key) == new_mtime
    with Catalog(ws) as cat:  # the flipped byte fails the file's CRC: the catalog says so
        assert cat.episodes("path = $p", {"p": key})["status"][0] == "invalid"
    with monkeypatch.context() as m:  # and the catalog just written is trusted again
        _no_duckdb(m)
        assert not index_workspace(ws).wrote


def test_a_catalog_changed_by_another_writer_is_not_trusted(ws) -> None:
    index_workspace(ws)
    assert not index_workspace(ws).wrote
    key = "episodes/ep0003.mcap"
    con = duckdb.connect(str(Workspace(ws).catalog_path))  # in place, past the writer lock and the state file
    try:
        con.execute("DELETE FROM episodes WHERE path = ?", [key])
    finally:
        con.close()
    report = index_workspace(ws)
    assert report.added == [key] and report.wrote  # the full path saw the row missing and read the file again
    with Catalog(ws) as cat:
        assert cat.episodes("path = $p", {"p": key}).height == 1


def _spy_full_path(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls: list[int] = []
    real = indexer._known_state

    def spy(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(indexer, "_known_state", spy)
    return calls


def _outcome(report) -> tuple:
    return (report.added, report.updated, report.removed, report.unchanged + len(report.touched),
            report.invalid_total, report.wrote)


def test_a_state_file_that_cannot_be_written_leaves_the_index_a_success(ws, monkeypatch) -> None:
    state = Workspace(ws).root / index_state.STATE_FILE
    invalid = index_workspace(ws).invalid_total
    n = len(list(Workspace(ws).episodes_dir.glob("*.mcap")))
    state.unlink()
    state.mkdir()  # the state's path cannot be replaced or unlinked: every save and invalidate fails
    p = sorted(Workspace(ws).episodes_dir.glob("*.mcap"))[1]
    os.utime(p, ns=(p.stat().st_atime_ns, p.stat().st_mtime_ns + 1))
    report = index_workspace(ws)  # a write (the touch), then a failed save
    assert report.touched == [f"episodes/{p.name}"] and report.invalid_total == invalid
    calls = _spy_full_path(monkeypatch)
    report = index_workspace(ws)  # no-change run: no state to trust, full path, the same answer
    assert calls and not report.wrote and report.unchanged == n and report.invalid_total == invalid
    state.rmdir()

    def full_disk(*_a, **_k):
        raise OSError(errno.ENOSPC, "No space left on device")

    with monkeypatch.context() as m:
        m.setattr(os, "replace", full_disk)  # the catalog was written; only its state fails
        index_workspace(ws)
    assert not state.exists()
    calls.clear()
    assert _outcome(index_workspace(ws))[3:] == (n, invalid, False) and calls


def test_a_state_left_behind_by_a_swap_is_not_trusted(ws) -> None:
    state = Workspace(ws).root / index_state.STATE_FILE
    index_workspace(ws)
    old = state.read_bytes()
    p = sorted(Workspace(ws).episodes_dir.glob("*.mcap"))[0]
    p.unlink()  # the catalog is rewritten without it ...
    assert index_workspace(ws).removed == [f"episodes/{p.name}"]
    state.write_bytes(old)  # ... and the old state comes back (as if its invalidate had failed)
    with Catalog(ws) as cat:
        n = cat.episodes().height
    report = index_workspace(ws)
    assert report.unchanged + len(report.touched) == n  # the new catalog's count, not the old state's


def _hostile(state: Path, kind: str) -> None:
    good = json.loads(state.read_text())
    state.unlink()
    if kind == "fifo":
        os.mkfifo(state)
    elif kind == "nested":
        state.write_text("[" * 3000 + "]" * 3000)
    else:
        text = json.dumps({**good, "invalid_total": 12345}).replace("12345", kind)
        state.write_text(text)


@pytest.mark.parametrize("kind", ["nested", "1e999", "-7", "fifo"])
def test_a_hostile_state_file_is_ignored(ws, monkeypatch, kind) -> None:
    state = Workspace(ws).root / index_state.STATE_FILE
    index_workspace(ws)
    saved = state.read_bytes()
    state.unlink()
    expected = _outcome(index_workspace(ws))  # no state file: the full path's answer
    state.write_bytes(saved)
    _hostile(state, kind)
    calls = _spy_full_path(monkeypatch)
    assert _outcome(index_workspace(ws)) == expected and calls
