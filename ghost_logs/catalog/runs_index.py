"""Training runs in the catalog: ``runs`` rows from ``W/runs/*/config.json`` and offline goal
evaluations (``W/runs/*/goal_eval/*.parquet``, written by ``ghost eval-goals``) as
``goal_predictions`` rows whose ``policy`` is ``offline:<run-id>@<step>``.

The run folders are the truth, as the episode files are: the indexer mirrors them on every write
and notices a change through :func:`runs_fingerprint` (stored in ``catalog_meta`` under
:data:`FINGERPRINT_KEY`). Reads JSON and
Parquet only; imports nothing of ``training``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import duckdb

from ghost_logs.workspace import (
    CHECKPOINT_GLOB,
    CHECKPOINTS_DIR,
    GOAL_EVAL_DIR,
    RUN_CONFIG_FILE,
    RunLayout,
    Workspace,
)

FINGERPRINT_KEY = "runs_fingerprint"
OFFLINE_PREFIX = "offline:"


def _files(ws: Workspace) -> list[Path]:
    d = ws.runs_dir
    if not d.is_dir():
        return []
    return sorted([*d.glob(f"*/{RUN_CONFIG_FILE}"), *d.glob(f"*/{GOAL_EVAL_DIR}/*.parquet"),
                   *d.glob(f"*/{CHECKPOINTS_DIR}/{CHECKPOINT_GLOB}")])


def runs_fingerprint(ws: Workspace) -> str:
    """Hash of (path, size, mtime) of every run file the catalog mirrors; '' without runs."""
    files = _files(ws)
    if not files:
        return ""
    h = hashlib.sha256()
    for p in files:
        st = p.stat()
        h.update(f"{p.relative_to(ws.root)}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def _latest_checkpoint(ws: Workspace, run: RunLayout) -> str | None:
    """The newest checkpoint's path relative to the workspace (``runs/<id>/checkpoints/step_<N>.pt``)."""
    cks = run.checkpoints()
    return str(cks[max(cks)].relative_to(ws.root)) if cks else None


def refresh_runs(con: duckdb.DuckDBPyConnection, ws: Workspace) -> None:
    """Replace the ``runs`` rows and the offline ``goal_predictions`` rows from the run folders.
    Call inside the indexer's write, after episode rows (which delete goal rows by episode)."""
    con.execute("DELETE FROM runs")
    con.execute("DELETE FROM goal_predictions WHERE starts_with(policy, ?)", [OFFLINE_PREFIX])
    for run in ws.runs():
        try:
            info: dict[str, Any] = json.loads(run.config_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        con.execute(
            "INSERT INTO runs VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            [info.get("run_id", run.run_id), run.run_id, info.get("method"), info.get("split"), info.get("created_at"),
             info.get("status"), json.dumps(info, sort_keys=True), _latest_checkpoint(ws, run)],
        )
        for pq in run.goal_eval_files():
            cols = [r[0] for r in con.execute("DESCRIBE SELECT * FROM read_parquet(?)", [str(pq)]).fetchall()]
            table_cols = {r[0] for r in con.execute("DESCRIBE goal_predictions").fetchall()}
            use = [c for c in cols if c in table_cols]
            names = ", ".join(f'"{c}"' for c in use)
            con.execute(f"INSERT INTO goal_predictions ({names}) SELECT {names} FROM read_parquet(?)", [str(pq)])
