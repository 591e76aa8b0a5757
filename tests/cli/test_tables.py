"""Tables as a user meets them through ``ghost``: they fit 120 columns by default, ``--wide`` (and
JSON) shows every cell in full, so a path can be copied; a missing workspace is named as missing
before anything else is said."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ghost_logs.catalog.indexer import index_workspace
from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode
from ghost_logs.testing.rollouts import RolloutSpec, write_rollouts
from tests.cli.parsers import ghost_env, run_ghost

pytestmark = pytest.mark.slow

DEEP = "episodes/real/2026-12-16_lab-a_operator-kim/session_0003_with_a_long_descriptive_name"
CHECKPOINT = "hi=hi-mugs-20261216-101010-abcdef@step_002000,lo=lo-mugs-20261216-111111-fedcba@step_002000"


@pytest.fixture(scope="module")
def ws(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("tables") / "ws"
    for i in range(2):
        write_synthetic_episode(root / DEEP / f"mug-in-bin_teleop_episode_{i:04d}_recorded_by_the_left_arm.mcap",
                                num_steps=10, seed=i, cameras=default_cameras(32, 24))
    write_rollouts(root / "episodes" / "rollouts", [
        RolloutSpec(policy="ghost", checkpoint=CHECKPOINT, task="mug-in-bin", seed=s, steps_completed=2) for s in (1, 2)])
    index_workspace(root)
    return root


def ghost(ws: Path, *args: str) -> str:
    out = run_ghost(*args, "-w", str(ws), cwd=ws.parent)
    assert out.returncode == 0, out.stderr
    return out.stdout


def widest(text: str) -> int:
    return max(len(line) for line in text.splitlines())


def test_episodes_fit_120_columns_and_wide_shows_whole_paths(ws):
    paths = sorted(r["path"] for r in json.loads(ghost(ws, "episodes", "--format", "json", "--columns", "path")))
    assert len(paths) == 4 and all(len(p) > 120 for p in paths if p.startswith(DEEP))
    table = ghost(ws, "episodes")
    assert widest(table) <= 120 and not any(p in table for p in paths if p.startswith(DEEP))
    cut = [line.split()[0] for line in table.splitlines() if "teleop" in line]
    assert len(cut) == 2 and all(c.startswith("…") and c.endswith("_left_arm.mcap") for c in cut)  # the end kept
    wide = ghost(ws, "episodes", "--wide")
    assert all(p in wide for p in paths)


def test_report_fits_120_columns_and_wide_shows_everything(ws):
    table = ghost(ws, "report")
    assert widest(table) <= 120 and "ghost" in table and CHECKPOINT not in table
    wide = ghost(ws, "report", "--wide")
    assert CHECKPOINT in wide and "goal err left_tip med/p90 m" in wide
    rows = json.loads(ghost(ws, "report", "--format", "json"))
    assert [(r["label"], r["checkpoint"], r["n"]) for r in rows] == [("ghost", CHECKPOINT, 2)]
    assert ghost(ws, "report", "--format", "markdown").startswith("| method | task | checkpoint |")


@pytest.mark.parametrize("command", [["report"], ["dashboard", "--port", "8766"], ["episodes"], ["stats"]])
def test_a_missing_workspace_is_said_to_be_missing(tmp_path, command):
    out = run_ghost(*command, "-w", "missing_ws", cwd=tmp_path, env=ghost_env())
    assert out.returncode == 2 and out.stdout == ""  # nothing served, nothing printed before the error
    (line,) = out.stderr.strip().splitlines()
    assert line.startswith("ghost: error: ") and "missing_ws" in line and "does not exist" in line, line
    assert "no catalog yet" not in line  # not "no catalog yet; build it with `ghost index`"
    assert not (tmp_path / "missing_ws").exists()


def test_a_narrow_table_cuts_text_before_names_and_numbers():
    import polars as pl

    from ghost_logs.cli.common import format_table

    df = pl.DataFrame({"method": ["ghost-shipped", "oracle"], "task": ["plate-on-table", "mug-on-table"],
                       "checkpoint": [CHECKPOINT, "lo=lo-x"], "success %": ["100.0 ± 0.0", "40.0 ± 40.0"],
                       "err m": ["0.020/0.097", "–/–"]})
    lines = format_table(df, width=60).splitlines()
    assert max(map(len, lines)) <= 60
    body = "\n".join(lines[1:])
    assert "ghost-shipped" in body and "100.0 ± 0.0" in body and "40.0 ± 40.0" in body and "0.020/0.097" in body
    assert CHECKPOINT not in body and "…" in body  # the free text gave way
