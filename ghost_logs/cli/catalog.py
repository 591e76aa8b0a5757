"""``ghost index | episodes | split | annotate`` — thin wrappers over the catalog functions."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import polars as pl

from ghost_logs.catalog.workspace import DEFAULT_WORKSPACE
from ghost_logs.errors import CatalogError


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


def print_frame(df: pl.DataFrame, fmt: str) -> None:
    if fmt == "csv":
        flat = df.with_columns(
            pl.col(c).map_elements(lambda v: json.dumps(v.to_list() if hasattr(v, "to_list") else v),
                                   return_dtype=pl.Utf8)
            for c, t in df.schema.items() if t.is_nested()
        )
        sys.stdout.write(flat.write_csv())
    elif fmt == "json":
        sys.stdout.write(df.write_json() + "\n")
    else:
        print(format_table(df))


def format_table(df: pl.DataFrame, max_width: int = 60) -> str:
    """Plain aligned columns, one row per line (paths are never wrapped), long cells cut with '…'."""
    def cell(v: object) -> str:
        s = "" if v is None else str(v.to_list() if hasattr(v, "to_list") else v)
        return s if len(s) <= max_width else s[: max_width - 1] + "…"

    rows = [[cell(v) for v in r] for r in df.iter_rows()]
    widths = [max([len(c)] + [len(r[i]) for r in rows]) for i, c in enumerate(df.columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(df.columns, widths, strict=True)).rstrip()]
    lines += ["  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.append(f"({df.height} rows)")
    return "\n".join(lines)


def _index(args: argparse.Namespace) -> int:
    from ghost_logs.catalog.indexer import index_workspace

    def progress(i: int, n: int, key: str) -> None:
        if n >= 20 and (i % 50 == 0 or i == n):
            print(f"  reading {i}/{n} {key}", file=sys.stderr)

    report = index_workspace(args.workspace, args.paths, full=args.full, wait_s=args.wait, progress=progress,
                             jobs=args.jobs)
    for path, reason in report.invalid:
        print(f"INVALID {path}: {reason}")
    for path, reason in report.skipped:
        print(f"SKIPPED {path}: {reason}")
    for path in report.vanished:
        print(f"VANISHED {path}: deleted while indexing; skipped")
    print(report.summary())
    return 0


def _episodes(args: argparse.Namespace) -> int:
    from ghost_logs.catalog.catalog import Catalog

    with Catalog(args.workspace) as cat:
        cols = args.columns.split(",") if args.columns else None
        if cols is None and args.format == "table":
            cols = ["path", "episode_id", "status", "kind", "embodiment", "task", "num_steps", "success", "reason"]
        df = cat.query(args.table, args.where, parse_params(args.param), columns=cols, limit=args.limit)
    print_frame(df, args.format)
    return 0


def _split_create(args: argparse.Namespace) -> int:
    from ghost_logs.catalog.splits import create_split

    s = create_split(args.workspace, args.name, args.where, parse_params(args.param), val_frac=args.val_frac,
                     seed=args.seed, stratify=None if args.stratify == "none" else args.stratify,
                     overwrite=args.overwrite)
    c = s.data["counts"]
    print(f"wrote {s.path}: {c['total']} episodes ({c['train']} train, {c['val']} val)")
    return 0


def _split_list(args: argparse.Namespace) -> int:
    from ghost_logs.catalog.splits import list_splits, load_split

    for name in list_splits(args.workspace):
        d = load_split(args.workspace, name).data
        c = d["counts"]
        print(f"{name}\t{c['total']} episodes\t{c['train']} train\t{c['val']} val\t{d['created_at']}\t{d['predicate']}")
    return 0


def _split_show(args: argparse.Namespace) -> int:
    from ghost_logs.catalog.splits import load_split

    d = load_split(args.workspace, args.name).data
    if args.json:
        print(json.dumps(d, indent=1))
        return 0
    print(f"split {d['name']} (created {d['created_at']}, software {d['software_version']})")
    print(f"  predicate: {d['predicate']}   params: {json.dumps(d['params'])}")
    print(f"  val_frac {d['val_frac']}, seed {d['seed']}, stratify {d['stratify']}")
    c = d["counts"]
    print(f"  {c['total']} episodes: {c['train']} train, {c['val']} val")
    for key in ("by_task", "by_embodiment"):
        for k, v in c[key].items():
            print(f"    {key[3:]:<10} {k:<24} train {v['train']:>6}  val {v['val']:>6}")
    return 0


def _split_check(args: argparse.Namespace) -> int:
    from ghost_logs.catalog.splits import check_split

    result = check_split(args.workspace, args.name, full=args.full)
    print(result.summary())
    return 0 if result.ok else 1


def _annotate(args: argparse.Namespace) -> int:
    from ghost_logs.catalog.annotations import annotate

    episode = args.episode
    if not episode.endswith(".mcap"):  # an episode id: find its file through the catalog
        from ghost_logs.catalog.catalog import Catalog

        with Catalog(args.workspace) as cat:
            hits = cat.episodes("episode_id = $id", {"id": episode}, columns=["path"])
        if hits.height != 1:
            raise CatalogError(f"episode {episode!r}: {hits.height} catalog rows match; give the .mcap path instead")
        episode = str(cat.episode_path(hits["path"][0]))
    side = annotate(episode, args.step, args.label, remove=args.remove, move_to=args.move_to, annotator=args.annotator)
    print(f"wrote {side}; run `ghost index` to update the catalog")
    return 0


def _export(args: argparse.Namespace) -> int:
    from ghost_logs.catalog.export import export_parquet

    part = None if args.partition_by == "none" else args.partition_by
    counts = export_parquet(args.workspace, args.out, partition_by=part, overwrite=args.overwrite)
    print(f"exported to {args.out}: " + ", ".join(f"{t} {n}" for t, n in counts.items()))
    return 0


def _workspace_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workspace", "-w", default=DEFAULT_WORKSPACE,
                   help=f"workspace folder holding episodes/ and catalog.duckdb (default: {DEFAULT_WORKSPACE})")


def _query_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--where", default=None,
                   help="one SQL expression over the table's columns, e.g. \"task = $task AND success\"")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", help="bind $NAME (repeatable)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("index", help="build or refresh the workspace catalog from its episode files")
    _workspace_arg(p)
    p.add_argument("paths", nargs="*", help="extra .mcap files or folders (besides WORKSPACE/episodes)")
    p.add_argument("--full", action="store_true", help="rebuild from scratch, re-reading every file")
    p.add_argument("--wait", type=float, default=60.0, help="seconds to wait for another running index")
    p.add_argument("--jobs", "-j", type=int, default=None,
                   help="processes reading changed files (default 1; pays off for thousands of files on many cores)")
    p.set_defaults(func=_index)

    p = sub.add_parser("episodes", help="list catalog rows matching a predicate")
    _workspace_arg(p)
    _query_args(p)
    p.add_argument("--table", default="episodes",
                   choices=["episodes", "cameras", "subgoals", "steps", "outcomes", "goal_predictions", "runs", "splits"])
    p.add_argument("--columns", help="comma-separated columns (default: a summary for table output, all otherwise)")
    p.add_argument("--limit", type=int, default=None)
    p.add_argument("--format", choices=["table", "csv", "json"], default="table")
    p.set_defaults(func=_episodes)

    sp = sub.add_parser("split", help="create, list, show and check frozen training splits")
    ssub = sp.add_subparsers(dest="split_command", metavar="COMMAND", required=True)
    p = ssub.add_parser("create", help="freeze the ok episodes matching --where into splits/NAME.json")
    p.add_argument("name")
    _workspace_arg(p)
    p.add_argument("--where", required=True, help="one SQL expression over episodes columns")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", help="bind $NAME (repeatable)")
    p.add_argument("--val-frac", type=float, default=0.1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stratify", default="task", help="episodes column to stratify by (task, embodiment, kind, ...) or none")
    p.add_argument("--overwrite", action="store_true", help="replace an existing split of that name")
    p.set_defaults(func=_split_create)
    p = ssub.add_parser("list", help="the workspace's splits")
    _workspace_arg(p)
    p.set_defaults(func=_split_list)
    p = ssub.add_parser("show", help="a split's predicate, counts and assignment")
    p.add_argument("name")
    _workspace_arg(p)
    p.add_argument("--json", action="store_true", help="print the whole split file")
    p.set_defaults(func=_split_show)
    p = ssub.add_parser("check", help="exit 1 if any file of the split changed or vanished")
    p.add_argument("name")
    _workspace_arg(p)
    p.add_argument("--full", action="store_true", help="hash every file, even when size and mtime match")
    p.set_defaults(func=_split_check)

    cp = sub.add_parser("catalog", help="catalog maintenance: export")
    csub = cp.add_subparsers(dest="catalog_command", metavar="COMMAND", required=True)
    p = csub.add_parser("export", help="write every table as hive-partitioned Parquet (DuckDB/Spark/Trino read it)")
    p.add_argument("out", help="output folder")
    _workspace_arg(p)
    p.add_argument("--partition-by", default="task", help="task, embodiment, kind, source or none")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=_export)

    p = sub.add_parser("annotate", help="add, relabel, move or remove a human sub-goal annotation")
    p.add_argument("episode", help="an episode .mcap path, or an episode id looked up in the catalog")
    _workspace_arg(p)
    p.add_argument("--step", type=int, required=True, help="the step the sub-goal is reached at")
    p.add_argument("--label", help="sub-goal label, e.g. grasp")
    p.add_argument("--remove", action="store_true", help="remove the annotation at --step")
    p.add_argument("--move-to", type=int, default=None, help="move the annotation at --step to this step")
    p.add_argument("--annotator", default="", help="who annotated (stored in the sidecar)")
    p.set_defaults(func=_annotate)
