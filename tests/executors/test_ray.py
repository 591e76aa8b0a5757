"""``--executor ray`` against the local pool on a 2-CPU Ray cluster the tests start themselves:
the same episode bytes, a failed task retried then named, a killed worker losing only its own
episode, a rerun resuming without duplicates, one catalog writer, the same LeRobot export."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import psutil
import pytest

from ghost_logs.catalog.indexer import index_workspace
from ghost_logs.errors import CatalogError, ExecutorError
from ghost_logs.executors import ExecutorSpec, LocalPool, RayExecutor, Task, import_ray, open_executor
from ghost_logs.workspace import Workspace
from sim.config import EpisodeConfig
from sim.model import SceneConfig
from sim.record import RecordJob, record_episodes
from tests.executors import tasks

pytestmark = pytest.mark.slow

RAY = ExecutorSpec("ray")
CFG = EpisodeConfig(scene=SceneConfig(width=64, height=48), max_steps=30)
ROOT = Path(__file__).resolve().parents[2]


def job(ws: Path, episodes: int = 2, **kw: object) -> RecordJob:
    return RecordJob("mug-in-bin", "robot", episodes, 21, ws, config=CFG, **kw)


def digests(paths: list[Path] | list[str]) -> list[str]:
    return [hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in paths]


def kill_a_writer(folder: Path, pattern: str, timeout_s: float = 120.0) -> Path:
    """SIGKILL the worker (a process under this one) that has a file ``folder/pattern`` open: what
    a crashed node or the OOM killer does mid-episode. Returns the file it was writing."""
    me, deadline = psutil.Process(), time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for f in folder.glob(pattern):
            for p in me.children(recursive=True):
                try:
                    if any(o.path == str(f.resolve()) for o in p.open_files()):
                        time.sleep(0.2)  # some steps in
                        p.send_signal(signal.SIGKILL)
                        return f
                except psutil.Error:
                    continue
        time.sleep(0.02)
    raise AssertionError(f"no worker wrote {folder}/{pattern} within {timeout_s} s")


@pytest.fixture(scope="module")
def local_episodes(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return record_episodes(job(tmp_path_factory.mktemp("local")), progress=False)


def test_ray_records_the_same_bytes_as_this_process(ray_cluster, local_episodes, tmp_path):
    on_ray = record_episodes(job(tmp_path, executor=RAY), progress=False)
    assert [p.name for p in on_ray] == [p.name for p in local_episodes]
    assert digests(on_ray) == digests(local_episodes)


def test_a_killed_worker_loses_only_its_episode_and_a_rerun_resumes(ray_cluster, local_episodes, tmp_path):
    import threading

    folder = Workspace.of(tmp_path).episodes_dir
    folder.mkdir(parents=True)
    killed: list[Path] = []
    killer = threading.Thread(target=lambda: killed.append(kill_a_writer(folder, ".*.partial")))
    killer.start()
    with pytest.raises(ExecutorError) as err:  # no retries: the death is reported, naming the episode
        record_episodes(job(tmp_path, executor=replace(RAY, retries=0)), progress=False)
    killer.join()
    lost = killed[0].name.split(".")[1] + ".mcap"  # .<name>.mcap.<token>.partial
    assert f"task {folder / lost} failed 1 time(s)" in str(err.value)
    other = next(p for p in local_episodes if p.name != lost)
    assert digests([folder / other.name]) == digests([other])  # the other episode finished, whole
    assert not (folder / lost).exists()
    again = record_episodes(job(tmp_path, executor=RAY, resume=True), progress=False)
    assert digests(again) == digests(local_episodes)  # resumed: the lost one recorded, none twice
    assert sorted(p.name for p in folder.glob("*.mcap")) == sorted(p.name for p in local_episodes)
    # the catalog, its summaries read by Ray tasks and written here, holds the same as a local index
    index_workspace(tmp_path, executor=RAY)
    rows = _episodes(tmp_path)
    index_workspace(tmp_path, full=True)
    assert rows == _episodes(tmp_path) and len(rows) == 2 and len({r[1] for r in rows}) == 2


def _catalog(ws: Path, sql: str) -> list[tuple]:
    import duckdb

    with duckdb.connect(str(Workspace.of(ws).catalog_path), read_only=True) as con:
        return con.execute(sql).fetchall()


def _episodes(ws: Path) -> list[tuple]:
    return _catalog(ws, "SELECT path, episode_id, status, num_steps, sha256, reason FROM episodes ORDER BY path")


def test_a_worker_killed_mid_rollout_is_retried_and_a_rerun_runs_nothing(ray_cluster, tmp_path):
    import threading

    from training.eval.config import EvalSpec, RolloutConfig
    from training.eval.evaluate import evaluate

    spec = EvalSpec("noop", rollout=RolloutConfig(width=48, height=36, max_steps=40))
    killed: list[Path] = []
    rollouts = Workspace.of(tmp_path).rollouts_dir
    rollouts.mkdir(parents=True)
    killer = threading.Thread(target=lambda: killed.append(kill_a_writer(rollouts, "*/.*.partial")))
    killer.start()
    first = evaluate(spec, ["mug-in-bin"], 2, 9, tmp_path, progress=False, workers=RAY)
    killer.join()
    assert killed and len(first.results) == 2 and first.resumed == 0  # Ray ran the killed rollout again
    files = sorted(first.folder.glob("*.mcap"))
    assert [Path(r.path).name for r in first.results] == [f.name for f in files]
    again = evaluate(spec, ["mug-in-bin"], 2, 9, tmp_path, progress=False, workers=RAY)
    assert again.resumed == 2 and sorted(first.folder.glob("*.mcap")) == files
    [(n, ids)] = _catalog(tmp_path, "SELECT count(*), count(DISTINCT episode_id) FROM episodes WHERE status = 'ok'")
    assert n == ids == 2


def test_lerobot_export_on_ray_is_the_local_export(ray_cluster, local_episodes, tmp_path):
    from ghost_logs.catalog.splits import create_split
    from ghost_logs.interop.lerobot.export import export_lerobot

    ws = local_episodes[0].parents[1]
    if not (ws / "splits").exists():
        index_workspace(ws)
        create_split(ws, "all", "", val_frac=0.0)
    here = export_lerobot(ws, "all", tmp_path / "here", progress=False)
    there = export_lerobot(ws, "all", tmp_path / "there", progress=False, executor=RAY)
    files = sorted(p.relative_to(here.out) for p in here.out.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(there.out) for p in there.out.rglob("*") if p.is_file())
    assert any(f.suffix == ".mp4" for f in files) and any(f.suffix == ".parquet" for f in files)
    assert digests([here.out / f for f in files]) == digests([there.out / f for f in files])


@pytest.mark.parametrize("where", ["ray", "pool"])
def test_a_failed_task_is_retried_then_named(ray_cluster, tmp_path, where):
    def executor(retries: int):
        return RayExecutor(replace(RAY, retries=retries)) if where == "ray" else LocalPool(2, retries)

    with executor(1) as ex:  # each fails once, runs again; in order through a window of 2
        out = list(ex.run([Task(f"t{i}", tasks.fails_first, (str(tmp_path / f"m{i}"), i)) for i in range(4)],
                          window=2, ordered=True))
    assert out == [(0, 0), (1, 2), (2, 4), (3, 6)]
    with executor(2) as ex, pytest.raises(ExecutorError, match=r"task ep-7 failed 3 time\(s\), the last: "
                                                               r"RuntimeError: broken input 7"):
        list(ex.run([Task("ep-7", tasks.always_fails, (7,))]))
    with executor(2) as ex, pytest.raises(CatalogError, match="bad predicate"):  # a user error: at once
        list(ex.run([Task("q", tasks.refuses, (str(tmp_path / "calls"),))]))
    assert (tmp_path / "calls").read_text() == "x\n"


def test_missing_ray_and_an_address_nothing_answers_are_one_line_errors(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(ExecutorError, match=r"needs Ray.*pip install 'ray==2\.60\.0'"):
        import_ray()
    monkeypatch.delitem(sys.modules, "ray")
    with pytest.raises(ExecutorError, match=r"ray=127\.0\.0\.1:1: nothing answers there.*ray start --head"):
        from ghost_logs.executors import _connect

        _connect(import_ray(), "127.0.0.1:1")
    for bad in ("ray=", "local=host:1", "dask"):
        with pytest.raises(ExecutorError):
            ExecutorSpec.parse(bad)
    assert ExecutorSpec.parse("ray=10.0.0.5:6379").address == "10.0.0.5:6379"
    monkeypatch.setenv("GHOST_RAY_ADDRESS", "10.0.0.9:6379")
    assert ExecutorSpec.parse("ray").ray_address() == "10.0.0.9:6379"
    assert type(open_executor(None, 1)).__name__ == "InProcess"


def test_the_local_default_never_imports_ray(tmp_path):
    (tmp_path / "episodes").mkdir()
    code = ("import sys; from ghost_logs.cli.main import main; rc = main(['index', '-w', sys.argv[1], '-q']); "
            "sys.exit(rc if 'ray' not in sys.modules else 99)")
    run = subprocess.run([sys.executable, "-c", code, str(tmp_path)], env={**os.environ, "PYTHONPATH": str(ROOT)},
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
