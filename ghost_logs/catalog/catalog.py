"""``Catalog``: the one read API over ``<workspace>/catalog.duckdb`` — training and dashboards use it.

Every method takes an optional untrusted ``where`` predicate with bound ``params`` and returns a
Polars frame. Reads go through sandboxed read-only connections (see :mod:`ghost_logs.catalog.query`),
one per thread and kept open (opening one costs ~40 ms), so concurrent readers (the dashboard's
sessions) never queue behind each other; every query runs within the catalog's
:class:`~ghost_logs.catalog.bounds.QueryLimits`. ``ghost index`` replaces the catalog file atomically;
before each query the catalog checks the file's identity (inode, mtime) and reopens when it was
replaced, so a long-lived dashboard sees every finished index run and never a half-written one.
Queries that must agree with each other run inside ``with catalog.snapshot():``.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import duckdb
import polars as pl

from ghost_logs.catalog.bounds import QueryLimits
from ghost_logs.catalog.query import run_predicate
from ghost_logs.catalog.sandbox import sandboxed_connect
from ghost_logs.catalog.schema import QUERYABLE_TABLES
from ghost_logs.errors import CatalogError
from ghost_logs.workspace import Workspace

_ORDER = {
    "episodes": "path",
    "cameras": "episode_id, camera",
    "subgoals": 'episode_id, source, "index"',
    "steps": "episode_id, step",
    "outcomes": "episode_id, subgoal_index, step",
    "goal_predictions": "episode_id, step, subgoal_index",
    "findings": "episode_id, rule, first_step",
    "episode_quality": "episode_id",
    "runs": "run_id",
    "splits": "name",
}


class Catalog:
    """Read the workspace catalog. Thread-safe: each thread has its own connection."""

    def __init__(self, workspace: str | os.PathLike[str] | Workspace | None = None, *,
                 limits: QueryLimits | None = None) -> None:
        self.workspace = Workspace.of(workspace)
        self.path = self.workspace.catalog_path
        self.limits = limits or QueryLimits()
        self._local = threading.local()  # .con, .identity, .pinned of this thread
        self._registry_lock = threading.Lock()  # guards only the list of open connections
        self._open: list[duckdb.DuckDBPyConnection] = []

    # ------------------------------------------------------------------ connection
    def _file_identity(self) -> tuple[int, int, int]:
        try:
            st = self.path.stat()
        except FileNotFoundError:
            raise CatalogError(
                f"{self.path}: no catalog yet; build it with `ghost index --workspace {self.workspace.root}`"
            ) from None
        return st.st_ino, st.st_mtime_ns, st.st_size

    def _connection(self) -> duckdb.DuckDBPyConnection:
        loc = self._local
        con = getattr(loc, "con", None)
        if getattr(loc, "pinned", 0) and con is not None:
            return con
        ident = self._file_identity()
        if con is None or ident != loc.identity:
            self._drop_thread_connection()
            try:
                con = sandboxed_connect(self.path, limits=self.limits)
            except duckdb.Error as exc:
                raise CatalogError(
                    f"{self.path}: cannot open the catalog read-only ({str(exc).splitlines()[0]}); "
                    f"`ghost index --workspace {self.workspace.root}` repairs a damaged catalog") from None
            loc.con, loc.identity = con, ident
            with self._registry_lock:
                self._open.append(con)
        return con

    def _drop_thread_connection(self) -> None:
        con = getattr(self._local, "con", None)
        if con is not None:
            with self._registry_lock:
                self._open = [c for c in self._open if c is not con]
            con.close()
            self._local.con = None

    @contextlib.contextmanager
    def snapshot(self) -> Iterator[Catalog]:
        """Pin the catalog version for this thread: every query inside sees the same index run, even
        if ``ghost index`` replaces the file meanwhile (the old file stays readable until released)."""
        self._connection()
        self._local.pinned = getattr(self._local, "pinned", 0) + 1
        try:
            yield self
        finally:
            self._local.pinned -= 1

    def close_connection(self) -> None:
        """Close this thread's connection (the next query opens a fresh one)."""
        self._drop_thread_connection()

    def close(self) -> None:
        """Close every thread's connection."""
        with self._registry_lock:
            cons, self._open = self._open, []
        for con in cons:
            con.close()
        self._local = threading.local()

    def __enter__(self) -> Catalog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ queries
    def query(
        self,
        table: str,
        where: str | None = None,
        params: Mapping[str, Any] | None = None,
        *,
        columns: list[str] | None = None,
        limit: int | None = None,
        order_by: str | None = None,
    ) -> pl.DataFrame:
        """Rows of ``table`` matching ``where`` (untrusted SQL expression; ``$name`` binds ``params``),
        in the table's natural order or by ``order_by`` (trusted column names)."""
        if table not in QUERYABLE_TABLES:
            raise CatalogError(f"unknown catalog table {table!r}; tables are {', '.join(QUERYABLE_TABLES)}")
        return run_predicate(self._connection(), table, where, params, columns=columns,
                             order_by=order_by or _ORDER[table], limit=limit, limits=self.limits)

    def episodes(self, where: str | None = None, params: Mapping[str, Any] | None = None, **kw: Any) -> pl.DataFrame:
        """One row per indexed file (status ok / incomplete / invalid, with the reason)."""
        return self.query("episodes", where, params, **kw)

    def cameras(self, where: str | None = None, params: Mapping[str, Any] | None = None, **kw: Any) -> pl.DataFrame:
        return self.query("cameras", where, params, **kw)

    def subgoals(self, where: str | None = None, params: Mapping[str, Any] | None = None, **kw: Any) -> pl.DataFrame:
        return self.query("subgoals", where, params, **kw)

    def steps(self, where: str | None = None, params: Mapping[str, Any] | None = None, **kw: Any) -> pl.DataFrame:
        return self.query("steps", where, params, **kw)

    def outcomes(self, where: str | None = None, params: Mapping[str, Any] | None = None, **kw: Any) -> pl.DataFrame:
        return self.query("outcomes", where, params, **kw)

    def goal_predictions(
        self, where: str | None = None, params: Mapping[str, Any] | None = None, **kw: Any
    ) -> pl.DataFrame:
        return self.query("goal_predictions", where, params, **kw)

    def runs(self, where: str | None = None, params: Mapping[str, Any] | None = None, **kw: Any) -> pl.DataFrame:
        return self.query("runs", where, params, **kw)

    def splits(self, where: str | None = None, params: Mapping[str, Any] | None = None, **kw: Any) -> pl.DataFrame:
        return self.query("splits", where, params, **kw)

    def aggregate(self, sql: str, params: Mapping[str, Any] | None = None, *, what: str) -> pl.DataFrame:
        """Run the library's own ``sql`` (trusted text, never a user's; ``$name`` binds ``params``)
        over the catalog's tables and the ``steps`` view within :attr:`limits` (time; memory and
        threads are the connection's): the analyses' joins and window functions in one query.
        ``what`` names it in errors."""
        from ghost_logs.catalog.query import run_bounded

        return run_bounded(self._connection(), sql, params, self.limits, what)

    def summary(
        self, by: str | list[str] = "task", where: str | None = None, params: Mapping[str, Any] | None = None,
        *, table: str = "episodes",
    ) -> pl.DataFrame:
        """Counts per value of ``by`` (episodes, ok, successes, success rate, steps, hours), under the
        same sandbox as every query; see :mod:`ghost_logs.catalog.summary`."""
        from ghost_logs.catalog.summary import summarize

        if table not in QUERYABLE_TABLES:
            raise CatalogError(f"unknown catalog table {table!r}; tables are {', '.join(QUERYABLE_TABLES)}")
        return summarize(self._connection(), table, [by] if isinstance(by, str) else by, where, params, self.limits)

    def columns(self, table: str) -> list[str]:
        """The columns of ``table``."""
        from ghost_logs.catalog.summary import table_columns

        return table_columns(self._connection(), table)

    def meta(self) -> dict[str, str]:
        """``catalog_meta``: schema and software version, last update time."""
        return dict(self._connection().execute("SELECT key, value FROM catalog_meta").fetchall())

    def episode_path(self, path_key: str) -> Path:
        """The file behind an ``episodes.path`` value."""
        return self.workspace.resolve(path_key)
