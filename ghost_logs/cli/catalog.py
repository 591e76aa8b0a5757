"""``ghost index | episodes [rm|mv|set] | stats | catalog export | annotate`` — thin wrappers over the
catalog functions (splits: :mod:`ghost_logs.cli.splits`)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from ghost_logs.catalog.schema import QUERYABLE_TABLES
from ghost_logs.cli.common import (
    add_executor,
    add_options,
    executor_spec,
    existing_workspace,
    format_table,
    print_frame,
    resolve_episode,
)
from ghost_logs.errors import CatalogError, QueryError
from ghost_logs.text import printable

__all__ = ["format_table", "parse_params", "print_frame", "query_args", "register"]

TABLES = QUERYABLE_TABLES  # every table a predicate may name, the doctor's findings included
# What `ghost episodes` shows in table format when no --columns are given (other tables: every column).
SUMMARY_COLUMNS = ["path", "episode_id", "status", "kind", "embodiment", "task", "num_steps", "success", "reason"]


def parse_params(items: list[str] | None) -> dict[str, Any]:
    """``k=v`` pairs; ``v`` is read as JSON when it parses (``3``, ``0.5``, ``true``, ``"x"``), else a string."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.isidentifier():
            raise CatalogError(f"--param {item!r} must look like NAME=VALUE, used as $NAME in the predicate")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def _index(args: argparse.Namespace) -> int:
    from ghost_logs.catalog.indexer import index_workspace

    def progress(i: int, n: int, key: str) -> None:
        if not args.quiet and n >= 20 and (i % 50 == 0 or i == n):
            print(f"  reading {i}/{n} {key}", file=sys.stderr)

    executor = executor_spec(args)
    report = index_workspace(args.workspace, args.paths, full=args.full, wait_s=args.wait, progress=progress,
                             jobs=args.jobs, executor=executor)
    for path, reason in report.invalid:
        print(printable(f"INVALID {path}: {reason}"))
    for path, reason in report.skipped:
        print(printable(f"SKIPPED {path}: {reason}"))
    for path in report.vanished:
        print(printable(f"VANISHED {path}: deleted while indexing; skipped"))
    for path in report.orphaned:
        print(printable(f"ORPHANED {path}: its episode file is gone"))
    print(printable(report.summary()))
    return 0


def _columns(cat: object, table: str, wanted: list[str] | None) -> list[str] | None:
    """Check ``--columns`` against the table, listing the valid ones when one is unknown."""
    from ghost_logs.catalog.summary import check_columns

    if wanted is None:
        return None
    check_columns(wanted, cat.columns(table), table)  # type: ignore[attr-defined]
    return wanted


def _with_columns_hint(exc: QueryError, cat: object, table: str) -> QueryError:
    """DuckDB's "column not found" plus the table's columns, so a typo is fixed in one go."""
    if "SQL strings take single quotes" in str(exc):  # the fix is the quotes, not another column
        return exc
    if "not found" in str(exc) or "does not have a column" in str(exc):
        return QueryError(f"{exc}; the columns of {table!r} are: {', '.join(cat.columns(table))}")  # type: ignore[attr-defined]
    return exc


def _episodes(args: argparse.Namespace) -> int:
    from ghost_logs.catalog.catalog import Catalog

    existing_workspace(args.workspace)
    with Catalog(args.workspace) as cat:
        cols = _columns(cat, args.table, [c.strip() for c in args.columns.split(",")] if args.columns else None)
        if cols is None and args.format == "table" and args.table == "episodes":
            cols = SUMMARY_COLUMNS
        try:
            df = cat.query(args.table, args.where, parse_params(args.param), columns=cols, limit=args.limit)
        except QueryError as exc:
            raise _with_columns_hint(exc, cat, args.table) from None
    print_frame(df, args.format, wide=args.wide)
    return 0


def _stats(args: argparse.Namespace) -> int:
    from ghost_logs.catalog.catalog import Catalog

    existing_workspace(args.workspace)
    by = None if args.by is None else [c.strip() for c in args.by.split(",") if c.strip()]
    with Catalog(args.workspace) as cat:
        try:
            df = cat.summary(by, args.where, parse_params(args.param), table=args.table)
        except QueryError as exc:
            raise _with_columns_hint(exc, cat, args.table) from None
    if args.format == "table":  # readable; csv and json keep full precision
        import polars as pl

        df = df.with_columns(pl.col(c).round(3) for c in ("success_rate", "hours") if c in df.columns)
    print_frame(df, args.format, wide=args.wide)
    return 0


def _rm(args: argparse.Namespace) -> int:
    from ghost_logs.catalog.files import remove_episode

    for episode in args.episodes:
        for p in remove_episode(resolve_episode(args.workspace, episode), workspace=args.workspace):
            print(printable(f"removed {p}"))
    print("run `ghost index` to update the catalog")
    return 0


def _mv(args: argparse.Namespace) -> int:
    from ghost_logs.catalog.files import move_episode

    for a, b in move_episode(resolve_episode(args.workspace, args.episode), args.dest, workspace=args.workspace):
        print(printable(f"moved {a} -> {b}"))
    print("run `ghost index` to update the catalog (splits that froze the old path report it as moved)")
    return 0


def _set(args: argparse.Namespace) -> int:
    from ghost_logs.catalog.metadata import set_episode_meta

    outcome = {k: v for k, v in (("success", args.success), ("score", args.score),
                                 ("steps_completed", args.steps_completed), ("steps_total", args.steps_total),
                                 ("failure_reason", args.failure_reason)) if v is not None}
    if args.unknown_outcome:
        outcome["success"] = None
    metadata = {k: v for k, v in (("task", args.task), ("instruction", args.instruction), ("operator", args.operator),
                                  ("variant", args.variant)) if v is not None}
    if args.objects is not None:
        metadata["objects"] = [o.strip() for o in args.objects.split(",") if o.strip()]
    side = set_episode_meta(resolve_episode(args.workspace, args.episode), outcome=outcome, metadata=metadata,
                            clear=args.clear, editor=args.editor, workspace=args.workspace)
    print(f"wrote {side}; run `ghost index` to update the catalog")
    return 0


def _annotate(args: argparse.Namespace) -> int:
    from ghost_logs.catalog.annotations import annotate

    side = annotate(resolve_episode(args.workspace, args.episode), args.step, args.label, remove=args.remove,
                    move_to=args.move_to, annotator=args.annotator, workspace=args.workspace)
    print(f"wrote {side}; run `ghost index` to update the catalog")
    return 0


def _export(args: argparse.Namespace) -> int:
    from ghost_logs.catalog.export import export_parquet

    part = None if args.partition_by == "none" else args.partition_by
    counts = export_parquet(args.workspace, args.out, partition_by=part, overwrite=args.overwrite)
    print(f"exported to {args.out}: " + ", ".join(f"{t} {n}" for t, n in counts.items()))
    return 0


def query_args(p: argparse.ArgumentParser, what: str = "the table's") -> None:
    p.add_argument("--where", default=None,
                   help=f"one SQL expression over {what} columns, e.g. \"task = $task AND success\"")
    p.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="bind $NAME in --where to VALUE (JSON when it parses, else text); repeatable")


def _register_episodes(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("episodes", help="list catalog rows matching a predicate; rm, mv or correct an episode",
                       description="List catalog rows (any table), or with a sub-command remove, move or correct "
                       "an episode together with its sidecars.")
    add_options(p, workspace="holding episodes/ and catalog.duckdb", table="table")
    query_args(p)
    p.add_argument("--table", default="episodes", choices=TABLES, help="catalog table to list (default episodes)")
    p.add_argument("--columns", help="comma-separated columns (default: a summary of episodes in table format, "
                   "all columns otherwise)")
    p.add_argument("--limit", type=int, default=None, help="at most this many rows")
    p.set_defaults(func=_episodes)
    esub = p.add_subparsers(dest="episodes_command", metavar="COMMAND", required=False)

    r = esub.add_parser("rm", help="delete episode files with their sidecars and .rrd exports")
    r.add_argument("episodes", nargs="+", metavar="EPISODE", help="a .mcap path, or an episode id from the catalog")
    add_options(r, workspace="holding episodes/ and catalog.duckdb", inherited=True)
    r.set_defaults(func=_rm)

    m = esub.add_parser("mv", help="move or rename an episode file with its sidecars and .rrd export")
    m.add_argument("episode", help="a .mcap path, or an episode id from the catalog")
    m.add_argument("dest", help="the new .mcap path, or a folder (existing, or ending in / to be created)")
    add_options(m, workspace="holding episodes/ and catalog.duckdb", inherited=True)
    m.set_defaults(func=_mv)

    s = esub.add_parser("set", help="set or correct an episode's outcome and metadata (a sidecar that survives "
                        "re-indexing; the .mcap is never rewritten)")
    s.add_argument("episode", help="a .mcap path, or an episode id from the catalog")
    add_options(s, workspace="holding episodes/ and catalog.duckdb", inherited=True)
    g = s.add_mutually_exclusive_group()
    g.add_argument("--success", dest="success", action="store_const", const=True, default=None,
                   help="the episode succeeded")
    g.add_argument("--failure", dest="success", action="store_const", const=False, help="the episode failed")
    g.add_argument("--unknown-outcome", action="store_true", help="success unknown (NULL in the catalog)")
    s.add_argument("--score", type=float, help="score in [0, 1]")
    s.add_argument("--steps-completed", type=int, help="sub-goal steps achieved")
    s.add_argument("--steps-total", type=int, help="sub-goal steps of the task")
    s.add_argument("--failure-reason", help="why it failed, e.g. 'mug dropped'")
    s.add_argument("--task", help="correct the task name")
    s.add_argument("--instruction", help="correct the language instruction")
    s.add_argument("--operator", help="correct the operator")
    s.add_argument("--variant", help="correct the variant")
    s.add_argument("--objects", help="correct the objects, comma-separated")
    s.add_argument("--clear", action="store_true", help="drop earlier corrections before applying these")
    s.add_argument("--editor", default="", help="who made the correction (stored in the sidecar)")
    s.set_defaults(func=_set)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("index", help="build or refresh the workspace catalog from its episode files")
    add_options(p, workspace="holding episodes/ and catalog.duckdb", quiet=True)
    p.add_argument("paths", nargs="*", help="extra .mcap files or folders (besides WORKSPACE/episodes)")
    p.add_argument("--full", action="store_true", help="rebuild from scratch, re-reading every file")
    p.add_argument("--wait", type=float, default=60.0, help="seconds to wait for another running index (default 60)")
    p.add_argument("--jobs", "-j", type=int, default=None,
                   help="processes reading changed files (default 1; pays off for thousands of files on many cores)")
    add_executor(p)
    p.set_defaults(func=_index)

    _register_episodes(sub)

    p = sub.add_parser("stats", help="count episodes, outcomes and success rate per task (or any columns)",
                       description="Counts per group, under the same sandbox as every query.")
    add_options(p, workspace="holding episodes/ and catalog.duckdb", table="table")
    p.add_argument("--by", default=None, help="comma-separated columns to group by (default task, taken from the "
                   "episode for tables without one; '' for one total row)")
    p.add_argument("--table", default="episodes", choices=TABLES, help="catalog table to count (default episodes)")
    query_args(p)
    p.set_defaults(func=_stats)

    cp = sub.add_parser("catalog", help="catalog maintenance: export")
    csub = cp.add_subparsers(dest="catalog_command", metavar="COMMAND", required=True)
    p = csub.add_parser("export", help="write every table as hive-partitioned Parquet (DuckDB/Spark/Trino read it)")
    p.add_argument("out", help="output folder")
    add_options(p, workspace="holding catalog.duckdb")
    p.add_argument("--partition-by", default="task", help="task, embodiment, kind, source or none (default task)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing export folder")
    p.set_defaults(func=_export)

    p = sub.add_parser("annotate", help="add, relabel, move or remove a human sub-goal annotation")
    p.add_argument("episode", help="an episode .mcap path, or an episode id looked up in the catalog")
    add_options(p, workspace="holding catalog.duckdb (to look up an episode id)")
    p.add_argument("--step", type=int, required=True, help="the step the sub-goal is reached at")
    p.add_argument("--label", help="sub-goal label, e.g. grasp")
    p.add_argument("--remove", action="store_true", help="remove the annotation at --step")
    p.add_argument("--move-to", type=int, default=None, help="move the annotation at --step to this step")
    p.add_argument("--annotator", default="", help="who annotated (stored in the sidecar)")
    p.set_defaults(func=_annotate)
