"""The no-change check of ``ghost index`` (ghost_logs.catalog.index_state): an unchanged workspace
is re-indexed without DuckDB, and every change — to an episode (down to its mtime's nanoseconds),
to the catalog by another writer — still takes the full path."""

from __future__ import annotations

import os

import duckdb
import pytest

import ghost_logs.catalog.indexer as indexer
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
