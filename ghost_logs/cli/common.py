"""Options every command group shares — the workspace, quiet mode, the output format of a table —
the printing of tables, and finding an episode by path or id.

Every ``ghost`` command group, the plugged-in ones (``sim``, ``train``, ``eval``, ``dashboard``)
included, defines these options through :func:`add_options`, so ``-w/--workspace`` honours
``$GHOST_WORKSPACE`` everywhere, ``-q/--quiet`` silences progress everywhere and ``--format``
offers the same choices wherever a table is printed (``tests/cli`` walks every parser to hold that).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from ghost_logs.errors import CatalogError
from ghost_logs.text import printable
from ghost_logs.workspace import DEFAULT_WORKSPACE, default_workspace

if TYPE_CHECKING:  # polars loads when a command prints a frame, not when the parser is built
    import polars as pl

    from ghost_logs.executors import ExecutorSpec

WORKSPACE_HELP = f"workspace folder (default: $GHOST_WORKSPACE if set, else ./{DEFAULT_WORKSPACE})"
# The output formats of every command that prints a table: aligned plain text, a Markdown table,
# or full-precision machine-readable rows.
FORMATS = ("table", "markdown", "csv", "json")
TABLE_WIDTH = 120  # characters a `table` fits in unless --wide: long cells are cut with '…'


def add_workspace(p: argparse.ArgumentParser, what: str = "holding episodes/ and catalog.duckdb", *,
                  inherited: bool = False) -> None:
    """``-w/--workspace``. The default is read when the parser is built (every `ghost` call), so
    GHOST_WORKSPACE is honoured. ``inherited``: a sub-command of a command that has the option
    too; its default must not overwrite a ``-w`` given before the sub-command's name."""
    p.add_argument("--workspace", "-w", default=argparse.SUPPRESS if inherited else str(default_workspace()),
                   metavar="DIR", help=f"{WORKSPACE_HELP.replace('workspace folder', f'workspace folder {what}')}")


def add_quiet(p: argparse.ArgumentParser, what: str = "no progress output, only results and problems") -> None:
    p.add_argument("--quiet", "-q", action="store_true", help=what)


def add_format(p: argparse.ArgumentParser, default: str = "table", extra: tuple[str, ...] = ()) -> None:
    """``--format``, one of :data:`FORMATS` (then a command's ``extra`` formats, e.g. ``sarif``), and ``--wide``."""
    choices = FORMATS + tuple(extra)
    if default not in choices:
        raise ValueError(f"default format {default!r} is not one of {choices}")
    more = "".join(f", {x}" for x in extra)
    p.add_argument("--format", choices=choices, default=default,
                   help=f"output format: table (aligned text), markdown, csv, json{more} (default {default})")
    p.add_argument("--wide", action="store_true",
                   help=f"table: every column and every cell in full (default: fit {TABLE_WIDTH} characters, "
                        "long cells cut with '…'; csv and json are never cut)")


def add_executor(p: argparse.ArgumentParser) -> None:
    """``--executor local|ray[=ADDRESS]``: where the command's tasks run (:mod:`ghost_logs.executors`)."""
    from ghost_logs.executors import EXECUTOR_HELP

    p.add_argument("--executor", default="local", metavar="local|ray[=ADDRESS]", help=EXECUTOR_HELP)


def executor_spec(args: argparse.Namespace) -> ExecutorSpec:
    """The parsed ``--executor`` (an :class:`~ghost_logs.executors.ExecutorSpec`; validated, nothing started)."""
    from ghost_logs.executors import ExecutorSpec

    return ExecutorSpec.parse(args.executor)


def add_options(p: argparse.ArgumentParser, *, workspace: str | None = None, inherited: bool = False,
                quiet: bool = False, table: str | None = None) -> None:
    """The shared options of one command: ``-w/--workspace`` when ``workspace`` (what the folder
    holds, for the help) is given, ``-q/--quiet`` when the command prints progress, ``--format``
    with default ``table`` when it prints a table."""
    if workspace is not None:
        add_workspace(p, workspace, inherited=inherited)
    if quiet:
        add_quiet(p)
    if table is not None:
        add_format(p, table)


QUIET_ENV = {"TQDM_DISABLE": "1", "HF_HUB_DISABLE_PROGRESS_BARS": "1"}


@contextmanager
def quiet_libraries(quiet: bool) -> Iterator[None]:
    """``-q`` silences the progress bars of the libraries a command calls as well (model weights
    loading, ...): tqdm reads ``TQDM_DISABLE`` for every bar not told otherwise, the Hugging Face
    libraries ``HF_HUB_DISABLE_PROGRESS_BARS`` when imported; worker processes inherit both. The
    environment is restored afterwards (``main`` may run several commands in one process)."""
    before = {k: os.environ.get(k) for k in QUIET_ENV}
    if quiet:
        os.environ.update(QUIET_ENV)
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def existing_workspace(workspace: str) -> Path:
    """The workspace's local folder (for one on object storage: its cache folder, made by ``ghost index``)."""
    from ghost_logs.workspace import Workspace

    ws = Workspace.of(workspace)
    root = ws.root
    if ws.remote and not root.is_dir():
        raise CatalogError(f"{ws.remote}: no local catalog of this remote workspace yet; run "
                           f"`ghost index --workspace {ws.remote}` first")
    if not root.is_dir():
        raise CatalogError(f"{root}: workspace folder does not exist; pass --workspace DIR (or set GHOST_WORKSPACE)")
    return root


def resolve_episode(workspace: str, episode: str) -> Path | str:
    """An episode given as a ``.mcap`` path or URL (kept a URL), or as an episode id looked up in the catalog."""
    if episode.endswith(".mcap"):
        from ghost_logs.storage import location

        return location(episode)
    from ghost_logs.catalog.catalog import Catalog

    with Catalog(workspace) as cat:
        hits = cat.episodes("episode_id = $id", {"id": episode}, columns=["path"])
        if hits.height != 1:
            raise CatalogError(f"episode {episode!r}: {hits.height} catalog rows match; give the .mcap path instead")
        return cat.episode_path(hits["path"][0])


def _cell(v: object) -> str:
    """A cell as text; unprintable characters (escape codes in a label, a newline in a path) escaped."""
    return "" if v is None else printable(str(v.to_list() if hasattr(v, "to_list") else v))


def _cut(s: str, width: int) -> str:
    """``s`` in at most ``width`` characters; a path keeps its end (the file name), other text its start."""
    if len(s) <= width:
        return s
    return "…" + s[len(s) - width + 1:] if "/" in s else s[: width - 1] + "…"


def fit_widths(header: list[int], cells: list[int], width: int, keep: frozenset[int] = frozenset()) -> list[int]:
    """Column widths whose aligned lines (two spaces between columns) fit ``width`` characters where
    they can: the widest column gives a character at a time, never below its header's width; the
    columns in ``keep`` (a row's name, numbers: a cut "100.0 ± …" says nothing) never give, the line
    grows instead."""
    widths = [max(h, c) for h, c in zip(header, cells, strict=True)]
    excess = sum(widths) + 2 * (len(widths) - 1) - width
    while excess > 0:
        i = max(range(len(widths)), key=lambda j: (widths[j] - header[j] > 0 and j not in keep, widths[j]))
        if widths[i] <= header[i] or i in keep:
            break  # the headers and the kept columns alone are wider than `width`: a longer line, not a cut number
        widths[i] -= 1
        excess -= 1
    return widths


_WORDISH = re.compile(r"[A-DF-Za-df-z_=@]")  # a letter (but the e of 1e-3) or a name's punctuation


def _kept(columns: list[list[str]]) -> frozenset[int]:
    """The first column (what names a row) unless it holds paths (cut keeping their file name), and
    every column whose cells are all numbers or empty."""
    first = {0} if columns and not any("/" in c for c in columns[0]) else set()
    return frozenset(first | {i for i, col in enumerate(columns) if col and all(not _WORDISH.search(c) for c in col)})


def format_table(df: pl.DataFrame, width: int | None = TABLE_WIDTH) -> str:
    """Plain aligned columns, one row per line (never wrapped), fitting ``width`` characters by cutting
    the longest cells with '…' (``None``: nothing is cut)."""
    rows = [[_cell(v) for v in r] for r in df.iter_rows()]
    full = [max([0] + [len(r[i]) for r in rows]) for i in range(df.width)]
    header = [len(c) for c in df.columns]
    widths = [max(h, c) for h, c in zip(header, full, strict=True)] if width is None else \
        fit_widths(header, full, width, _kept([[r[i] for r in rows] for i in range(df.width)]))
    rows = [[_cut(v, w) for v, w in zip(r, widths, strict=True)] for r in rows]
    lines = ["  ".join(c.ljust(w) for c, w in zip(df.columns, widths, strict=True)).rstrip()]
    lines += ["  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.append(f"({df.height} rows)")
    return "\n".join(lines)


def format_markdown(df: pl.DataFrame) -> str:
    """A Markdown table of every cell, never cut ('|' inside a cell escaped)."""
    def row(cells: list[str]) -> str:
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    lines = [row(list(df.columns)), "|" + "|".join("---" for _ in df.columns) + "|"]
    lines += [row([_cell(v) for v in r]) for r in df.iter_rows()]
    return "\n".join(lines)


def print_frame(df: pl.DataFrame, fmt: str, *, wide: bool = False) -> None:
    """``df`` on stdout in one of :data:`FORMATS`; ``wide``: table cells are never cut."""
    import polars as pl

    if fmt == "csv":
        flat = df.with_columns(
            pl.col(c).map_elements(lambda v: json.dumps(v.to_list() if hasattr(v, "to_list") else v),
                                   return_dtype=pl.Utf8)
            for c, t in df.schema.items() if t.is_nested()
        )
        sys.stdout.write(flat.write_csv())
    elif fmt == "json":
        sys.stdout.write(df.write_json() + "\n")
    elif fmt == "markdown":
        print(format_markdown(df))
    else:
        print(format_table(df, None if wide else TABLE_WIDTH))
