"""Export the catalog as hive-partitioned Parquet that DuckDB, Polars, Spark or Trino read in place.

``OUT/<table>/<partition>=<value>/*.parquet`` for every catalog table; child tables get the
partition column joined in from ``episodes`` so all tables partition alike. An empty table is one
empty ``OUT/<table>/data_0.parquet`` with the table's columns, so every table reads back. The export is
written beside ``OUT`` and renamed into place, so a reader never sees half an export.

``OUT`` may be an object-storage URL (``s3://bucket/prefix``): the export is written in the
workspace's local folder first and then uploaded file by file (each object whole or absent; an
export being replaced is deleted first, so readers should not read it while it is re-exported).
DuckDB reads it through fsspec (``con.register_filesystem``), Polars from fsspec file objects.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import duckdb

from ghost_logs import storage
from ghost_logs.catalog.sandbox import attach_catalog
from ghost_logs.catalog.schema import EPISODE_TABLES
from ghost_logs.errors import CatalogError
from ghost_logs.workspace import Workspace

PARTITION_COLUMNS = ("task", "embodiment", "kind", "source")


def _literal(path: Path) -> str:
    return "'" + str(path).replace("'", "''") + "'"


def export_parquet(
    workspace: str | os.PathLike[str] | Workspace,
    out: str | os.PathLike[str],
    *,
    partition_by: str | None = "task",
    overwrite: bool = False,
) -> dict[str, int]:
    """Write every table to ``out`` (a folder or an object-storage URL); returns rows per table."""
    ws = Workspace.of(workspace)
    where = storage.location(out)
    if isinstance(where, str):
        return _export_remote(ws, where, partition_by, overwrite)
    out = where
    if partition_by is not None and partition_by not in PARTITION_COLUMNS:
        raise CatalogError(f"--partition-by {partition_by!r} is not one of {', '.join(PARTITION_COLUMNS)} (or none)")
    if not ws.catalog_path.exists():
        raise CatalogError(f"{ws.catalog_path}: no catalog yet; run `ghost index --workspace {ws.root}` first")
    if out.exists() and not overwrite:
        raise CatalogError(f"{out}: exists; pass --overwrite to replace the export")
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    # Trusted code with a fixed query set: a normal connection (COPY needs file access), the catalog
    # attached read-only. User predicates never reach this connection.
    con = duckdb.connect(":memory:")
    counts: dict[str, int] = {}
    try:
        attach_catalog(con, ws.catalog_path)  # with the `steps` view over the step generations
        tables = ["episodes", *EPISODE_TABLES, "runs", "splits"]
        for table in tables:
            if partition_by and table == "episodes":
                select = "SELECT * FROM episodes"
            elif partition_by and table in EPISODE_TABLES:
                # an episode's partition value; invalid rows (NULL) land in __HIVE_DEFAULT_PARTITION__
                select = (f"SELECT t.*, e.{partition_by} FROM {table} t JOIN "
                          f"(SELECT DISTINCT episode_id, {partition_by} FROM episodes "
                          "WHERE episode_id IS NOT NULL AND duplicate_of IS NULL AND status <> 'invalid') e "
                          "USING (episode_id)")
            else:
                select = f"SELECT * FROM {table}"
            counts[table] = con.execute(f"SELECT count(*) FROM ({select})").fetchone()[0]
            target = tmp / table
            if partition_by and counts[table] and (table == "episodes" or table in EPISODE_TABLES):
                con.execute(f"COPY ({select}) TO {_literal(target)} (FORMAT parquet, PARTITION_BY ({partition_by}))")
            else:
                # an empty table still gets one (empty) file with its columns: a partitioned COPY of no
                # rows writes nothing, and `read_parquet('OUT/t/**/*.parquet')` fails on an empty folder
                target.mkdir()
                con.execute(f"COPY ({select}) TO {_literal(target / 'data_0.parquet')} (FORMAT parquet)")
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        con.close()
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)
    return counts


def _export_remote(ws: Workspace, url: str, partition_by: str | None, overwrite: bool) -> dict[str, int]:
    """Export into a local staging folder, then upload it under ``url``."""
    fs, path = storage.filesystem(url)
    try:
        exists = bool(fs.exists(path) and fs.ls(path))
    except FileNotFoundError:
        exists = False
    except OSError as exc:
        raise storage.failure(url, "looking up the export", exc) from None
    if exists and not overwrite:
        raise CatalogError(f"{url}: exists; pass --overwrite to replace the export")
    staging = ws.root / f".export-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    try:
        counts = export_parquet(ws, staging, partition_by=partition_by)
        if exists:
            storage.remove_tree(url)
        storage.publish_tree(staging, url)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return counts
