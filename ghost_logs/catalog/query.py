"""Untrusted predicates: one SQL expression over the catalog, run read-only and sandboxed.

Two layers, so that neither has to be perfect alone:

1. **Shape check** (:func:`check_predicate`): the expression is tokenized and parsed by DuckDB
   itself, inside ``SELECT * FROM <table> WHERE (<expr>)``. It must be one SELECT statement of
   exactly that shape; it may not contain ``;``, comments, or parentheses that close the wrapper;
   sub-queries may read only catalog tables; table functions (``read_csv``, ``glob``, ``range``...),
   CTEs and the few scalar functions that reach outside the database are refused.
2. **Sandbox** (:func:`~ghost_logs.catalog.sandbox.sandboxed_connect`): the query runs on a read-only connection opened with
   ``enable_external_access=false`` and ``lock_configuration=true``, so even a form the shape check
   missed cannot read or write a file, attach a database, load an extension or change a setting.

Values come in only as bound parameters (``$name``), never by string formatting.

Every query is also bounded (:mod:`ghost_logs.catalog.bounds`): memory, threads, a wall-clock
deadline at which the connection is interrupted, a row cap, and static bounds on the scalar
expressions DuckDB cannot interrupt. A predicate that is not plain (:func:`~ghost_logs.catalog.bounds.is_plain`)
runs in a worker process (:mod:`ghost_logs.catalog.query_worker`) killed at the deadline or at the
memory bound, because DuckDB cannot stop one vector's scalar evaluation. The user gets one line
naming the bound that stopped it.
"""

from __future__ import annotations

import contextlib
import json
import re
import threading
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import duckdb

from ghost_logs.catalog.bounds import QueryLimits, check_expression_size, is_plain, walk_nodes
from ghost_logs.catalog.schema import DDL, QUERYABLE_TABLES
from ghost_logs.errors import QueryError

if TYPE_CHECKING:  # polars is imported where frames are made: the query worker never loads it
    import polars as pl

MAX_PREDICATE_CHARS = 10_000

# Scalar functions that reach outside the database or its configuration. External access is off
# in the sandbox anyway; refusing them here gives a clear message instead of a permission error.
_REFUSED_FUNCTIONS = frozenset(
    {
        "getenv", "current_setting", "read_text", "read_blob", "read_csv", "read_csv_auto", "read_json",
        "read_json_auto", "read_json_objects", "read_parquet", "parquet_scan", "glob", "query", "query_table",
        "sniff_csv", "load", "install", "export", "import", "system", "shell",
    }
)

# Words that start a statement, never an expression: a clear refusal instead of a parser riddle
# (`ATTACH 'x'` alone would parse as a cast to an unknown type).
_STATEMENT_WORDS = frozenset(
    {
        "attach", "detach", "copy", "pragma", "set", "reset", "install", "load", "export", "import", "call",
        "create", "drop", "insert", "update", "delete", "alter", "use", "checkpoint", "vacuum", "begin",
        "commit", "rollback", "prepare", "execute", "deallocate", "summarize", "describe", "show", "explain",
    }
)

# ... except where a catalog table has a column of that name (`checkpoint`, a rollout's policy
# checkpoint): there the word is a column reference, and DuckDB parses it as one.
_COLUMN_NAMES = frozenset(
    m.group(1).lower() for table in QUERYABLE_TABLES if table in DDL
    for m in re.finditer(r"^\s*(\w+)\s+[A-Z]", DDL[table].split("(", 1)[1], re.M)
)
_REFUSED_WORDS = _STATEMENT_WORDS - _COLUMN_NAMES

_parser_lock = threading.Lock()
_parser: duckdb.DuckDBPyConnection | None = None


def _parser_connection() -> duckdb.DuckDBPyConnection:
    """An in-memory connection, sandboxed too, used only to parse (connecting costs ~40 ms)."""
    global _parser
    if _parser is None:
        _parser = duckdb.connect(
            ":memory:", config={"enable_external_access": False, "lock_configuration": True}
        )
    return _parser


def _check_tokens(expr: str) -> None:
    try:
        tokens = duckdb.tokenize(expr)
    except Exception as exc:  # the tokenizer raises plain RuntimeError-like types
        raise QueryError(f"predicate {expr!r} could not be tokenized ({exc})") from None
    depth = 0
    bounds = [t[0] for t in tokens] + [len(expr)]
    for (offset, kind), end in zip(tokens, bounds[1:], strict=True):
        text = expr[offset:end].strip()
        if kind in (duckdb.token_type.keyword, duckdb.token_type.identifier) and text.lower() in _REFUSED_WORDS:
            raise QueryError(
                f"predicate {expr!r}: {text.upper()} starts a statement; a predicate is one expression "
                "over catalog columns (no ATTACH, COPY, PRAGMA, SET, INSTALL, LOAD, ...)"
            )
        if kind == duckdb.token_type.comment:
            raise QueryError(f"predicate {expr!r}: comments are not allowed in a predicate; remove {text!r}")
        if kind == duckdb.token_type.operator:
            for ch in text:
                if ch == ";":
                    raise QueryError(
                        f"predicate {expr!r}: ';' is not allowed; a predicate is one expression, not statements"
                    )
                depth += ch == "("
                depth -= ch == ")"
                if depth < 0:
                    raise QueryError(f"predicate {expr!r}: unbalanced ')' at offset {offset}")
    if depth != 0:
        raise QueryError(f"predicate {expr!r}: unbalanced '('")


_SQL_STRING = re.compile(r"'(?:[^']|'')*'")
_QUOTED_NAME = re.compile(r'"((?:[^"]|"")*)"')
# A bare word with dashes, each part starting with a letter: a task name such as mug-in-bin that
# DuckDB reads as subtractions (or, with `in`, as a syntax error). `num_steps-1` is not one.
_DASHED_WORD = re.compile(r"(?<![\w$.])[A-Za-z_]\w*(?:-[A-Za-z_]\w*)+(?![\w(])")
_MISSING_COLUMN = re.compile(r'Referenced column "((?:[^"]|"")*)" not found')


def quote_hint(expr: str | None, message: str = "") -> str:
    """``"; SQL strings take single quotes: <expr fixed>"`` when ``expr`` failed because a text value
    was double-quoted (a column name in SQL) or left bare with dashes; else ``""``."""
    if not expr:
        return ""
    blank = _SQL_STRING.sub(lambda m: " " * len(m.group()), expr)  # positions kept, strings ignored
    fixed, missing = expr, {m.group(1) for m in _MISSING_COLUMN.finditer(message)}
    for m in reversed(list(_QUOTED_NAME.finditer(blank))):
        if m.group(1) in missing:
            fixed = fixed[: m.start()] + "'" + m.group(1).replace("'", "''") + "'" + fixed[m.end():]
    blank = _QUOTED_NAME.sub(lambda m: " " * len(m.group()), blank)
    for m in reversed(list(_DASHED_WORD.finditer(blank))):
        fixed = fixed[: m.start()] + f"'{m.group()}'" + fixed[m.end():]
    return f"; SQL strings take single quotes: {fixed}" if fixed != expr else ""


def check_predicate(expr: str, table: str) -> str:
    """Validate ``expr`` as a predicate over ``table``; return the SELECT that runs it.

    Raises :class:`QueryError` saying what is refused and why.
    """
    return _plan(expr, table)[0]


def _plan(expr: str, table: str) -> tuple[str, bool]:
    """The checked SELECT of ``expr`` and whether it is plain (may run in-process)."""
    if table not in QUERYABLE_TABLES:
        raise QueryError(f"unknown catalog table {table!r}; tables are {', '.join(QUERYABLE_TABLES)}")
    if not isinstance(expr, str) or not expr.strip():
        raise QueryError("the predicate is empty; give one SQL expression, e.g. \"task = 'mug-in-bin'\"")
    if len(expr) > MAX_PREDICATE_CHARS:
        raise QueryError(f"the predicate is {len(expr)} characters long; the limit is {MAX_PREDICATE_CHARS}")
    _check_tokens(expr)
    sql = f"SELECT * FROM {table} WHERE (\n{expr}\n)"
    try:
        statements = duckdb.extract_statements(sql)
    except duckdb.Error as exc:
        raise QueryError(f"predicate {expr!r} is not valid SQL: {_first_line(exc)}{quote_hint(expr)}") from None
    if len(statements) != 1 or statements[0].type != duckdb.StatementType.SELECT:
        raise QueryError(f"predicate {expr!r} must be one expression, not a statement or several")
    with _parser_lock:
        raw = _parser_connection().execute("SELECT json_serialize_sql($q)", {"q": sql}).fetchone()
    ast = json.loads(raw[0]) if raw else {"error": True}
    if ast.get("error"):
        raise QueryError(f"predicate {expr!r} is not valid SQL: {ast.get('error_message', 'parse error')}"
                         f"{quote_hint(expr)}")
    stmts = ast["statements"]
    node = stmts[0]["node"] if len(stmts) == 1 else {}
    if (
        node.get("type") != "SELECT_NODE"
        or node.get("modifiers")
        or node.get("group_expressions")
        or node.get("having")
        or node.get("qualify")
        or (node.get("from_table") or {}).get("table_name") != table
    ):
        raise QueryError(f"predicate {expr!r} must be a single expression for a WHERE clause")
    _check_nodes(expr, node.get("where_clause"))
    check_expression_size(expr, node.get("where_clause"))
    return sql, is_plain(node.get("where_clause"))


def _check_nodes(expr: str, where: Any) -> None:
    for n in walk_nodes(where):
        kind = n.get("type")
        if kind == "TABLE_FUNCTION":
            name = (n.get("function") or {}).get("function_name", "?")
            raise QueryError(f"predicate {expr!r}: table function {name}() is not allowed; query catalog tables only")
        if kind == "BASE_TABLE":
            name = n.get("table_name", "")
            if n.get("schema_name") or n.get("catalog_name"):
                raise QueryError(f"predicate {expr!r}: qualified table names are not allowed; write just {name!r}")
            if name not in QUERYABLE_TABLES:
                raise QueryError(
                    f"predicate {expr!r}: table {name!r} is not a catalog table; use one of {', '.join(QUERYABLE_TABLES)}"
                )
        if kind in ("SELECT_NODE", "SET_OPERATION_NODE", "RECURSIVE_CTE_NODE", "CTE_NODE"):
            if (n.get("cte_map") or {}).get("map"):
                raise QueryError(f"predicate {expr!r}: WITH (common table expressions) is not allowed")
        if n.get("class") == "FUNCTION":
            name = str(n.get("function_name", "")).lower()
            if name in _REFUSED_FUNCTIONS or name.startswith("read_") or name.endswith("_scan"):
                raise QueryError(f"predicate {expr!r}: function {name}() is not allowed in a predicate")


def _first_line(exc: BaseException) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__


def predicate_sql(table: str, where: str | None, params: Mapping[str, Any] | None = None) -> str:
    """The checked ``SELECT * FROM table WHERE (...)`` of an optional predicate (none: every row)."""
    return predicate_plan(table, where, params)[0]


def predicate_plan(table: str, where: str | None, params: Mapping[str, Any] | None = None) -> tuple[str, bool]:
    """:func:`predicate_sql` and whether the predicate is plain (see :func:`run_bounded`)."""
    if where is None or not str(where).strip():
        if params:
            raise QueryError(f"parameters {sorted(params)} were given without a predicate that uses them")
        return _plan("TRUE", table)
    return _plan(where, table)


def _time_bound(what: str, limits: QueryLimits) -> QueryError:
    return QueryError(f"{what} was stopped at its time bound of {limits.timeout_s:g} s (QueryLimits.timeout_s); "
                      "narrow the predicate or raise the bound")


def _memory_bound(what: str, limits: QueryLimits) -> QueryError:
    return QueryError(f"{what} was stopped at its memory bound of {limits.memory_limit} "
                      "(QueryLimits.memory_limit); narrow the predicate or raise the bound")


def _catalog_file(con: duckdb.DuckDBPyConnection) -> tuple[Path, bool]:
    """The catalog file ATTACHed on a sandboxed connection, and whether it has the steps view."""
    rows = con.execute("SELECT path FROM duckdb_databases() WHERE database_name = 'catalog'").fetchall()
    if not rows or not rows[0][0]:
        raise QueryError("the connection has no attached catalog to run an isolated query on")
    steps = con.execute("SELECT count(*) FROM duckdb_views() WHERE view_name = 'steps' AND NOT internal").fetchall()
    return Path(rows[0][0]), bool(steps[0][0])


def run_isolated(con: duckdb.DuckDBPyConnection, sql: str, params: Mapping[str, Any] | None, lim: QueryLimits,
                 what: str) -> pl.DataFrame:
    """Run ``sql`` over ``con``'s catalog in the worker process, killed at ``lim``'s deadline or when its
    resident memory passes ``lim.memory_limit``."""
    import polars as pl
    import pyarrow as pa

    from ghost_logs.catalog.query_worker import parse_bytes, worker_for

    path, steps = _catalog_file(con)
    worker = worker_for(parse_bytes(lim.memory_limit))
    tag, data = worker.run(path, steps, sql, dict(params) if params else None, lim, lim.timeout_s)
    if tag == b"A":
        return pl.from_arrow(pa.ipc.open_stream(data).read_all())  # type: ignore[return-value]
    if tag == b"T":
        raise _time_bound(what, lim)
    if tag == b"M":
        raise _memory_bound(what, lim)
    raise QueryError(f"{what} failed: {data.decode(errors='replace')}")


def run_bounded(con: duckdb.DuckDBPyConnection, sql: str, params: Mapping[str, Any] | None, lim: QueryLimits,
                what: str, *, plain: bool = True) -> pl.DataFrame:
    """Run trusted ``sql`` (built around a checked predicate) on a sandboxed connection within the
    bounds of ``lim`` (time here; memory and threads are the connection's); ``what`` names it in errors.
    A predicate that is not ``plain`` runs in the worker process instead (:func:`run_isolated`)."""
    if not plain:
        return run_isolated(con, sql, params, lim, what)
    import polars as pl

    with deadline(con, lim, what):
        try:
            rel = con.sql(sql, params=dict(params) if params else None)
            return pl.from_arrow(rel.to_arrow_table())  # type: ignore[return-value]
        except (duckdb.InterruptException, duckdb.OutOfMemoryException):
            raise  # named by deadline()
        except duckdb.Error as exc:
            raise QueryError(f"{what} failed: {_first_line(exc)}") from None


def run_predicate(
    con: duckdb.DuckDBPyConnection,
    table: str,
    where: str | None,
    params: Mapping[str, Any] | None = None,
    *,
    columns: list[str] | None = None,
    order_by: str = "",
    limit: int | None = None,
    limits: QueryLimits | None = None,
) -> pl.DataFrame:
    """Run ``where`` over ``table`` on ``con`` (a sandboxed connection) with bound ``params``,
    within ``limits`` (time, rows; memory and threads are the connection's).

    ``columns`` and ``order_by`` are the caller's (trusted code), checked to be plain identifiers.
    """
    lim = limits or QueryLimits()
    sql, plain = predicate_plan(table, where, params)
    cols = "*"
    if columns:
        for c in columns:
            if not c.replace("_", "").isalnum():
                raise QueryError(f"column name {c!r} is not a plain identifier")
        cols = ", ".join(f'"{c}"' for c in columns)
    sql = sql.replace("SELECT *", f"SELECT {cols}", 1)
    if order_by:
        for c in order_by.split(","):
            if not c.strip().replace("_", "").replace('"', "").isalnum():
                raise QueryError(f"order_by {order_by!r} must be a list of column names")
        sql += f" ORDER BY {order_by}"
    capped = limit is None or int(limit) > lim.max_rows
    sql += f" LIMIT {lim.max_rows + 1 if capped else int(limit)}"
    what = f"predicate {where!r}" if where else "query"
    try:
        result = run_bounded(con, sql, params, lim, f"{what} over table {table!r}", plain=plain)
    except QueryError as exc:
        raise QueryError(f"{exc}{quote_hint(where, str(exc))}") from None
    if capped and result.height > lim.max_rows:
        raise QueryError(f"{what} over table {table!r} matches more than {lim.max_rows} rows, the row bound "
                         "(QueryLimits.max_rows); narrow the predicate or pass limit=")
    return result  # type: ignore[return-value]


@contextlib.contextmanager
def deadline(con: duckdb.DuckDBPyConnection, limits: QueryLimits, what: str) -> Iterator[None]:
    """Interrupt ``con`` after ``limits.timeout_s``; a query stopped by a bound becomes one
    :class:`QueryError` line naming the bound."""
    fired = threading.Event()

    def interrupt() -> None:
        fired.set()
        con.interrupt()

    timer = threading.Timer(limits.timeout_s, interrupt)
    timer.daemon = True
    timer.start()
    try:
        yield
    except duckdb.InterruptException:
        raise _time_bound(what, limits) from None
    except duckdb.OutOfMemoryException:
        raise _memory_bound(what, limits) from None
    except (duckdb.Error, QueryError):
        if fired.is_set():
            raise _time_bound(what, limits) from None
        raise
    finally:
        timer.cancel()
