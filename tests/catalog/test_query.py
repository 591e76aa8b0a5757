"""Untrusted predicates: each refused form, and proof that none can read a file."""

from __future__ import annotations

import duckdb
import numpy as np
import pytest

from ghost_logs.catalog.catalog import Catalog
from ghost_logs.catalog.query import check_predicate
from ghost_logs.catalog.sandbox import sandboxed_connect
from ghost_logs.errors import QueryError
from ghost_logs.testing.catalog import synthetic_catalog

SECRET = "the-launch-code-is-0000"


@pytest.fixture(scope="module")
def cat(tmp_path_factory):
    root = tmp_path_factory.mktemp("qws")
    synthetic_catalog(root, 500, seed=1)
    c = Catalog(root)
    yield c
    c.close()


@pytest.fixture(scope="module")
def secret(tmp_path_factory):
    p = tmp_path_factory.mktemp("secret") / "secret.csv"
    p.write_text(f"code\n{SECRET}\n")
    return p


def test_plain_predicates_with_bound_parameters(cat):
    df = cat.episodes("task = $task AND num_steps > $n AND success", {"task": "mug-in-bin", "n": 200})
    assert df.height > 0
    assert set(df["task"]) == {"mug-in-bin"} and df["num_steps"].min() > 200 and df["success"].all()
    # a sub-query over another catalog table is allowed
    assert cat.episodes("episode_id IN (SELECT episode_id FROM episodes WHERE kind = 'human')").height > 0
    # statement words inside string literals are just text
    assert cat.episodes("task = 'set' OR variant = 'copy; attach'").height == 0


def test_a_column_named_like_a_statement_word_is_a_column(cat):
    # `checkpoint` is a DuckDB statement word and the rollouts' checkpoint column; counted directly
    # from the catalog file with plain DuckDB, outside the predicate path.
    with duckdb.connect(str(cat.path), read_only=True) as con:
        want = con.execute("SELECT count(*) FROM episodes WHERE checkpoint IS NULL OR checkpoint LIKE '%step_200'"
                           ).fetchone()[0]
    assert want > 0
    assert cat.episodes("checkpoint IS NULL OR checkpoint LIKE '%step_200'").height == want


def test_a_parameter_is_a_value_never_sql(cat):
    assert cat.episodes("task = $t", {"t": "x' OR '1'='1"}).height == 0
    assert cat.episodes("task = $t", {"t": "'; DROP TABLE episodes; --"}).height == 0
    assert cat.episodes().height == 500


@pytest.mark.parametrize(
    ("predicate", "message"),
    [
        ("true; DROP TABLE episodes", "';' is not allowed"),
        ("true; SELECT 1", "';' is not allowed"),
        ("true) UNION ALL SELECT * FROM episodes WHERE (true", "unbalanced"),
        ("true) ORDER BY (1", "unbalanced"),
        ("(true", "unbalanced"),
        ("true -- and a comment", "comments are not allowed"),
        ("true /* hidden */", "comments are not allowed"),
        ("episode_id IN (SELECT * FROM read_csv('{secret}'))", "table function read_csv"),
        ("episode_id IN (SELECT * FROM read_parquet('{secret}'))", "table function read_parquet"),
        ("episode_id IN (SELECT file FROM glob('/*'))", "table function glob"),
        ("(SELECT content FROM read_text('{secret}')) IS NOT NULL", "table function read_text"),
        ("episode_id IN (SELECT * FROM '{secret}')", "not a catalog table"),
        ("episode_id IN (SELECT * FROM range(10))", "table function range"),
        ("episode_id IN (WITH x AS (SELECT 1) SELECT * FROM x)", "WITH"),
        ("episode_id IN (SELECT episode_id FROM catalog.main.episodes)", "qualified table names"),
        ("episode_id IN (SELECT database_name FROM duckdb_databases())", "table function duckdb_databases"),
        ("getenv('HOME') IS NOT NULL", "function getenv"),
        ("current_setting('enable_external_access')", "function current_setting"),
        ("ATTACH '/tmp/x.db'", "ATTACH starts a statement"),
        ("true AND ATTACH '/tmp/x.db' IS NULL", "ATTACH starts a statement"),
        ("COPY episodes TO '/tmp/out.csv'", "COPY starts a statement"),
        ("PRAGMA database_list", "PRAGMA starts a statement"),
        ("SET enable_external_access = true", "SET starts a statement"),
        ("INSTALL httpfs", "INSTALL starts a statement"),
        ("LOAD httpfs", "LOAD starts a statement"),
        ("true; ATTACH '/tmp/x.db'", "not allowed"),
        ("task = 'mug' AND (DELETE FROM episodes)", "DELETE starts a statement"),
        ("nosuchcolumn = 1", "Referenced column"),
        ("task = $missing", "failed"),
    ],
)
def test_refused_predicate_forms(cat, secret, predicate, message):
    with pytest.raises(QueryError, match=message) as exc:
        cat.episodes(predicate.format(secret=secret))
    assert SECRET not in str(exc.value)


def test_over_long_predicate_is_refused(cat):
    with pytest.raises(QueryError, match="limit"):
        cat.episodes(" AND ".join(["true"] * 3000))


def test_the_sandbox_alone_refuses_file_access(cat, secret):
    """Second layer: even SQL that skipped the shape check cannot read, write or attach a file."""
    con = sandboxed_connect(cat.path)
    try:
        for sql in (
            f"SELECT * FROM read_csv('{secret}')",
            f"SELECT * FROM read_text('{secret}')",
            f"SELECT * FROM '{secret}'",
            "SELECT * FROM glob('/*')",
            f"ATTACH '{secret}.db' AS other",
            f"COPY episodes TO '{secret}.out'",
            "INSTALL httpfs",
            "LOAD httpfs",
        ):
            with pytest.raises(duckdb.Error) as exc:
                con.execute(sql).fetchall()
            assert SECRET not in str(exc.value), sql
        for sql in ("SET enable_external_access = true", "SET lock_configuration = false", "RESET enable_external_access"):
            with pytest.raises(duckdb.Error):
                con.execute(sql)
        with pytest.raises(duckdb.Error):
            con.execute("DELETE FROM episodes")  # read-only
        assert con.execute("SELECT count(*) FROM episodes").fetchone()[0] == 500
    finally:
        con.close()
    assert not (secret.parent / "secret.csv.out").exists()


def test_empty_predicate_is_refused_by_the_check_and_means_all_rows_in_the_api(cat):
    for empty in ("", "   "):
        with pytest.raises(QueryError, match="empty"):
            check_predicate(empty, "episodes")
    assert cat.episodes("").height == cat.episodes(None).height == 500


def test_check_predicate_returns_one_select(cat):
    sql = check_predicate("task = $t", "episodes")
    statements = duckdb.extract_statements(sql)
    assert len(statements) == 1 and statements[0].type == duckdb.StatementType.SELECT
    with pytest.raises(QueryError, match="unknown catalog table"):
        check_predicate("true", "duckdb_settings")


def test_rich_legal_predicates_over_real_rows(ws):
    from ghost_logs.catalog.indexer import index_workspace

    index_workspace(ws)
    with Catalog(ws) as c:
        high = c.steps("keypoints_m[4][3] > $z", {"z": 0.2})  # grasp centre above 20 cm
        assert high.height > 0 and all(np.asarray(k)[3, 2] > 0.2 for k in high["keypoints_m"])
        assert c.subgoals("list_max(list_transform(keypoints_m, lambda x: x[3])) > 0").height > 0
        failed = c.episodes("episode_id IN (SELECT o.episode_id FROM outcomes o JOIN subgoals s "
                            "USING (episode_id) WHERE NOT o.success AND s.label = 'grasp')")
        assert failed.height > 0 and not failed["success"].any()
        assert c.episodes("list_contains(objects, 'red_mug') AND task ILIKE '%bin%'").height > 0
