"""``steps`` in immutable generation files, so an index run never copies the big table.

Layout: ``<workspace>/catalog.steps/steps-<generation>-<id>.duckdb``, each holding one ``steps``
table with the step rows of the episodes read in one index run. The main catalog lists the
generations (``step_generations``) and which generation holds each episode's live rows
(``steps_location``); a re-read or removed episode just moves or loses its location row, its old
rows become garbage. Readers attach every listed generation read-only and see one ``steps`` view
of the live rows. When there are more than :data:`MAX_GENERATIONS` files or more than half of
the rows are garbage, the indexer compacts them into one new generation.

Generation files are written before the main file is swapped in, and deleted only after a swap
that no longer lists them; a reader that attached them keeps its open inode.
"""

from __future__ import annotations

from pathlib import Path

import duckdb

from ghost_logs.catalog.schema import STEPS_DDL
from ghost_logs.workspace import CATALOG_STEPS_DIR

MAX_GENERATIONS = 8
MAX_GARBAGE_FRACTION = 0.5


def literal(path: Path | str) -> str:
    return "'" + str(path).replace("'", "''") + "'"


def steps_dir(catalog_path: Path) -> Path:
    return catalog_path.parent / CATALOG_STEPS_DIR


def generations(con: duckdb.DuckDBPyConnection, catalog_alias: str = "") -> list[tuple[int, str]]:
    prefix = f"{catalog_alias}." if catalog_alias else ""
    return [(int(g), str(f)) for g, f in
            con.execute(f"SELECT generation, file FROM {prefix}step_generations ORDER BY generation").fetchall()]


def attach_steps_view(con: duckdb.DuckDBPyConnection, catalog_path: Path, catalog_alias: str = "catalog") -> None:
    """Attach every generation of the catalog (already attached as ``catalog_alias``) read-only and
    create the ``steps`` view of their live rows."""
    folder = steps_dir(catalog_path)
    gens = generations(con, catalog_alias)
    parts = []
    for g, name in gens:
        con.execute(f"ATTACH {literal(folder / name)} AS g{g} (READ_ONLY)")
        parts.append(f"SELECT {g} AS generation, * FROM g{g}.main.steps")
    if not parts:
        con.execute(STEPS_DDL.replace("CREATE TABLE steps", "CREATE TEMP TABLE steps", 1))
        return
    union = " UNION ALL ".join(parts)
    con.execute(
        f"CREATE TEMP VIEW steps AS SELECT s.* EXCLUDE (generation) FROM ({union}) s "
        f"SEMI JOIN {catalog_alias}.main.steps_location l "
        "ON s.episode_id = l.episode_id AND s.generation = l.generation"
    )


def create_generation(con: duckdb.DuckDBPyConnection, path: Path, alias: str) -> None:
    """A new, empty generation file attached read-write as ``alias``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    con.execute(f"ATTACH {literal(path)} AS {alias}")
    con.execute(STEPS_DDL.replace("CREATE TABLE steps", f"CREATE TABLE {alias}.main.steps", 1))


def generation_damage(catalog_path: Path, listed: list[tuple[str, int]],
                      con: duckdb.DuckDBPyConnection | None = None) -> str:
    """Why the step table is unusable ("" when every listed generation file is there, opens and
    holds the rows the catalog recorded for it). ``listed``: ``(file, num_rows)`` per generation;
    ``con``: a connection to attach them on (else a fresh in-memory one)."""
    folder = steps_dir(catalog_path)
    own = con is None
    if con is None:
        con = duckdb.connect(":memory:", config={"autoload_known_extensions": False,
                                                 "autoinstall_known_extensions": False})
    try:
        for i, (name, rows) in enumerate(listed):
            path = folder / name
            if not path.is_file():
                return f"step generation {CATALOG_STEPS_DIR}/{name} is missing"
            try:
                con.execute(f"ATTACH {literal(path)} AS chk{i} (READ_ONLY)")
                have = con.execute(f"SELECT count(*) FROM chk{i}.main.steps").fetchone()[0]
                con.execute(f"DETACH chk{i}")
            except duckdb.Error as exc:
                return f"step generation {CATALOG_STEPS_DIR}/{name} is unreadable ({str(exc).splitlines()[0]})"
            if have != rows:
                return f"step generation {CATALOG_STEPS_DIR}/{name} holds {have} rows, the catalog recorded {rows}"
    finally:
        if own:
            con.close()
    return ""
