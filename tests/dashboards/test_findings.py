"""The dashboard's view of `ghost doctor`'s findings, checked against the catalog's ``findings`` and
``episode_quality`` tables read directly with DuckDB."""

from __future__ import annotations

from pathlib import Path

import duckdb
import pytest

from ghost_logs.analysis import findings as F
from ghost_logs.analysis.browse import episode_table
from ghost_logs.catalog.catalog import Catalog
from ghost_logs.errors import CatalogError
from ghost_logs.workspace import Workspace

RANK_SQL = "CASE severity WHEN 'error' THEN 0 WHEN 'warn' THEN 1 ELSE 2 END"


def direct(ws: Path, sql: str, *params: object) -> list[tuple]:
    con = duckdb.connect(str(Workspace(ws).catalog_path), read_only=True)
    try:
        return con.execute(sql, list(params)).fetchall()
    finally:
        con.close()


def ids_by_name(ws: Path) -> dict[str, str]:
    return {Path(p).stem: e for p, e in direct(ws, "SELECT path, episode_id FROM episodes")}


def test_episode_findings_and_quality_match_the_tables(findings_ws):
    ids = ids_by_name(findings_ws)
    with Catalog(findings_ws) as cat:
        got = {n: F.episode_findings(cat, e) for n, e in ids.items()}
        quality = F.episode_quality(cat)
    for name, eid in ids.items():
        want = direct(findings_ws, f"SELECT rule, severity, first_step, last_step FROM findings WHERE episode_id = ? "
                                   f"ORDER BY {RANK_SQL}, first_step NULLS FIRST, rule", eid)
        assert got[name].select("rule", "severity", "first_step", "last_step").rows() == want
    assert got["clean"].height == 0 and "ROB001" in got["chatter"]["rule"].to_list()
    worst = dict(direct(findings_ws, f"SELECT episode_id, ['error', 'warn', 'info'][min({RANK_SQL}) + 1] "
                                     "FROM findings GROUP BY episode_id"))
    score = dict(direct(findings_ws, "SELECT episode_id, quality_score FROM episode_quality"))
    for row in quality.iter_rows(named=True):
        assert row["worst_severity"] == worst.get(row["episode_id"])
        assert row["quality_score"] == score[row["episode_id"]]
    assert set(quality["episode_id"]) == set(ids.values())


@pytest.mark.parametrize(("severities", "rules", "having"),
                         [(["error"], [], True), (["error"], [], False), ([], ["ROB001"], True),
                          (["warn", "info"], ["TIME003"], True), (["warn"], ["SUB004", "ROB001"], False)])
def test_findings_filter_keeps_what_the_table_says(findings_ws, severities, rules, having):
    with Catalog(findings_ws) as cat:
        table, quality, found = episode_table(cat), F.episode_quality(cat), cat.query("findings")
    kept = F.with_findings(table, quality, found, F.FindingsFilter(severities, rules, having))
    sev = severities or ["error", "warn", "info"]
    hit = {e for (e,) in direct(findings_ws, "SELECT DISTINCT episode_id FROM findings WHERE list_contains(?, severity)"
                                " AND (len(?) = 0 OR list_contains(?, rule))", sev, rules, rules)}
    everything = {e for (e,) in direct(findings_ws, "SELECT episode_id FROM episodes")}
    assert set(kept["episode_id"]) == (hit if having else everything - hit)
    counts = dict(F.severity_counts(F.with_findings(table, quality, found)).iter_rows())
    assert counts == {"error": 1, "warn": 1, "clean": 1}


def test_unknown_severity_is_refused():
    with pytest.raises(CatalogError, match="unknown severity 'fatal'.*error, warn, info"):
        F.FindingsFilter(severities=["fatal"])
