"""A dashboard process reads the catalog while `ghost index` processes write it."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

from ghost_logs.catalog.indexer import index_workspace
from ghost_logs.catalog.steps import steps_dir
from ghost_logs.testing.episodes import write_synthetic_episode
from ghost_logs.workspace import Workspace

READER = textwrap.dedent(
    """
    import json, sys, time
    from pathlib import Path
    from ghost_logs.catalog.catalog import Catalog
    cat = Catalog(sys.argv[1])
    stop = Path(sys.argv[2])
    counts, errors = [], []
    deadline = time.monotonic() + 900  # a bound only: the test's stop file ends the loop
    print("ready", flush=True)
    last = False
    while not last and time.monotonic() < deadline:
        last = stop.exists()  # one more read after the stop: the final state is always seen
        try:
            with cat.snapshot():  # two queries, one index run
                eps = cat.episodes(columns=["episode_id"])
                steps = cat.steps(columns=["episode_id"])
            # Never a half-indexed file: every listed episode has all of its 10 steps.
            counts.append([eps.height, steps.height])
        except Exception as exc:
            errors.append(f"{type(exc).__name__}: {exc}")
    print(json.dumps({"counts": counts, "errors": errors}))
    """
)


def test_reader_process_sees_whole_snapshots_while_index_writes(tmp_path: Path):
    ws = tmp_path / "ws"
    Workspace(ws).episodes_dir.mkdir(parents=True)
    write_synthetic_episode(Workspace(ws).episodes_dir / "e000.mcap", num_steps=10, seed=0, with_images=False)
    index_workspace(ws)
    reader = subprocess.Popen([sys.executable, "-c", READER, str(ws), str(tmp_path / "stop")], stdout=subprocess.PIPE, text=True,
                              cwd=Path(__file__).parents[2])
    assert reader.stdout.readline().strip() == "ready"
    for i in range(1, 11):  # each run adds one episode in another process; run 9 also compacts the
        # step generations and deletes files the reader may have attached
        write_synthetic_episode(Workspace(ws).episodes_dir / f"e{i:03d}.mcap", num_steps=10, seed=i, with_images=False)
        subprocess.run([sys.executable, "-m", "ghost_logs.cli.main", "index", "--workspace", str(ws)], check=True,
                       capture_output=True, cwd=Path(__file__).parents[2])
    (tmp_path / "stop").touch()
    out, _ = reader.communicate(timeout=60)
    result = json.loads(out.strip().splitlines()[-1])
    assert result["errors"] == []
    counts = result["counts"]
    assert len(counts) > 10
    assert all(steps == 10 * eps for eps, steps in counts)
    assert [c[0] for c in counts] == sorted(c[0] for c in counts)  # snapshots only move forward
    assert counts[0][0] == 1 and counts[-1][0] == 11  # and it saw every index run land
    assert len(list(steps_dir(Workspace(ws).catalog_path).glob("steps-*.duckdb"))) <= 8


def test_two_index_processes_at_once_do_not_corrupt(tmp_path: Path):
    ws = tmp_path / "ws"
    Workspace(ws).episodes_dir.mkdir(parents=True)
    for i in range(30):
        write_synthetic_episode(Workspace(ws).episodes_dir / f"e{i:03d}.mcap", num_steps=10, seed=i, with_images=False)
    cmd = [sys.executable, "-m", "ghost_logs.cli.main", "index", "--workspace", str(ws), "--wait", "120"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              cwd=Path(__file__).parents[2]) for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    summaries = sorted(o[0].strip().splitlines()[-1] for o in outs)
    # One did the work; the other waited for the lock and then found nothing to do.
    assert any("30 added" in s for s in summaries) and any("30 unchanged" in s for s in summaries)
    from ghost_logs.catalog.catalog import Catalog

    with Catalog(ws) as cat:
        assert cat.episodes().height == 30 and cat.steps().height == 300
