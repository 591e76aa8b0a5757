"""``ghost train`` / ``eval-goals`` / ``eval-actions`` as a user runs them: every argument is checked
before any work starts (one line naming it, nothing written), torch included — the checks run
even where torch (or tensorboard, or wandb) cannot be imported — and a split whose episodes lack a camera the config reads
is refused before a frame is cached, with the ``--set`` that trains on the cameras it has."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from ghost_logs.workspace import Workspace
from tests.cli.parsers import ghost_env, run_ghost
from tests.training.train_fixtures import make_workspace

BAD = [
    (["train", "hi", "--split", "all", "--steps", "0"], "--steps must be a whole number >= 1, got 0"),
    (["train", "dp", "--split", "all", "--steps", "-3"], "--steps must be a whole number >= 1, got -3"),
    (["train", "hi", "--split", "all", "--set", "layers=abc"], "HiConfig.layers expects int, got 'abc'"),
    (["train", "hi", "--split", "all", "--set", "pre={\"patch_px\": \"x\"}"], "patch_px expects int"),
    (["train", "hi", "--split", "all", "--train-set", "eval_evry=5"], "TrainConfig has no field 'eval_evry'"),
    (["train", "lo", "--split", "all", "--train-set", "seed=1.5"], "TrainConfig.seed expects int, got 1.5"),
    (["train", "hi", "--split", "nope"], "no split named 'nope'"),
    (["train", "hi", "--resume", "some-run", "--set", "layers=2"], "--set / --train-set / --config / --preset / --log / --init-from do not apply to --resume"),
    (["train", "hi", "--resume", "some-run", "--log", "tensorboard"], "--log / --init-from do not apply to --resume"),
    (["train", "hi", "--split", "all", "--log", "tensorboard,wandb"],
     "--log 'wandb': no such logger; accepted: tensorboard, wandb-offline (or none)"),
    (["eval-goals", "--run", "some-run", "--split", "all", "-k", "0"], "-k must be a whole number >= 1, got 0"),
    (["eval-actions", "--run", "some-run", "--split", "all", "--stride", "0"], "--stride must be a whole number >= 1"),
]


@pytest.fixture(scope="module")
def ws(tmp_path_factory) -> Path:
    return make_workspace(tmp_path_factory.mktemp("args") / "ws", robot=2, human=0)


@pytest.fixture(scope="module")
def no_torch(tmp_path_factory) -> dict[str, str]:
    """The environment with a ``torch`` (and the ``--log`` libraries) that cannot be imported first on the path."""
    fake = tmp_path_factory.mktemp("no_torch")
    for name in ("torch", "tensorboard", "wandb"):
        (fake / name).mkdir()
        (fake / name / "__init__.py").write_text(f"raise ImportError('{name} was imported to check an argument')\n")
    env = ghost_env()
    return {**env, "PYTHONPATH": os.pathsep.join([str(fake), env["PYTHONPATH"]])}


@pytest.mark.parametrize(("args", "message"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_a_bad_argument_is_one_line_before_any_work(ws, no_torch, args, message):
    got = run_ghost(*args, "-w", str(ws), "-q", cwd=ws, env=no_torch)
    err = got.stderr.strip().splitlines()
    assert got.returncode == 2 and len(err) == 1 and err[0].startswith("ghost: error:"), got.stderr[-2000:]
    assert message in err[0], err[0]
    assert not Workspace(ws).runs_dir.exists() and not Workspace(ws).frame_cache_dir.exists()


def test_a_split_without_the_configs_cameras_is_refused_before_caching(tmp_path):
    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.catalog.splits import create_split
    from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode

    ws = Workspace(tmp_path / "ws")
    ws.episodes_dir.mkdir(parents=True)
    left = [c for c in default_cameras() if c.name == "left"]
    write_synthetic_episode(ws.episodes_dir / "both.mcap", seed=0)
    write_synthetic_episode(ws.episodes_dir / "left_only.mcap", seed=1, cameras=left)
    index_workspace(ws.root)
    create_split(ws.root, "s", "true", val_frac=0.0)
    for method in ("hi", "dp"):
        got = run_ghost("train", method, "--split", "s", "-w", str(ws.root), "--steps", "1", "-q", cwd=tmp_path)
        err = got.stderr.strip().splitlines()
        assert got.returncode == 2 and len(err) == 1, got.stderr[-2000:]
        assert "left_only.mcap has ['left']" in err[0], err[0]
        # π_hi reads left and right, which the other episode has; DP also reads the wrist, which neither has
        assert ("both.mcap has ['left', 'right']" in err[0]) == (method == "dp"), err[0]
        assert not ws.frame_cache_dir.exists() and not ws.runs_dir.exists()
        fix = err[0].split("train on the cameras every episode has: ")[1]
        assert fix.startswith("--set ")
        field, value = fix[len("--set "):].split("=", 1)
        value = json.loads(value.strip("'"))
        cams = value if field == "cameras" else value["cameras"]
        assert cams == ["left"], fix
