"""``python -m bench --quick``: every stage yields a figure and its reference, or says why not.

No timing is asserted: the figures depend on the machine. What must hold is that the one command
runs every stage, that each measured row carries both sides and their ratio, and that the
Markdown table and the JSON it writes are the same rows.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from bench.__main__ import main

STAGES = ("sim", "read", "ghost index", "split create", "training loader", "LeRobot", "dashboard", "inference")


def test_quick_run_measures_every_stage_beside_its_reference(tmp_path: Path) -> None:
    assert main(["--quick", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "performance.json").read_text())
    rows = data["rows"]
    for stage in STAGES:
        assert any(stage in r["stage"] for r in rows), f"no row for {stage}"
    for r in rows:
        if r["status"] == "not measured":
            assert r["note"] and r["ours"] is None, r  # an explicit reason instead of a number
            assert not r["note"].startswith("failed"), r  # a stage that crashed is not a reason
            continue
        assert r["status"] in ("pass", "short", "info"), r
        for key in ("ours", "reference", "ratio"):
            assert isinstance(r[key], float) and math.isfinite(r[key]) and r[key] > 0, (key, r)
        assert math.isclose(r["ratio"], r["ours"] / r["reference"], rel_tol=1e-9), r
    machine = data["machine"]
    assert machine["cores"] >= 1 and machine["load_start"] and machine["load_end"]
    assert "--quick" in machine["command"]
    md = (tmp_path / "performance.md").read_text()
    table = [line for line in md.splitlines() if line.startswith("| ") and not line.startswith("| stage")]
    assert [line.split(" | ")[0][2:] for line in table] == [r["stage"] for r in rows]


def test_without_chromium_the_dashboard_row_says_so(tmp_path: Path, monkeypatch) -> None:
    from bench import dashboards_browser
    from bench.__main__ import QUICK, stage_dashboard

    monkeypatch.setattr(dashboards_browser, "CHROMIUM", str(tmp_path / "no-chromium"))
    monkeypatch.setenv("PATH", str(tmp_path))  # nor one on PATH
    (row,) = stage_dashboard(QUICK, tmp_path)
    assert row.status == "not measured" and row.ours is None and row.note.startswith("chromium not found"), row
    assert not any(tmp_path.iterdir())  # refused before building a workspace
