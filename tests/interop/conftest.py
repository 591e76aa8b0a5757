from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from ghost_logs.catalog.indexer import index_workspace
from ghost_logs.catalog.splits import create_split
from ghost_logs.interop.lerobot.export import export_lerobot
from ghost_logs.testing.episodes import write_synthetic_episode
from ghost_logs.workspace import Workspace


def make_split_workspace(root: Path, n: int = 3, steps: int = 12) -> Path:
    """``n`` synthetic teleop episodes with colour and depth, indexed, frozen into split ``s`` (all train)."""
    ws = Workspace(root)
    ws.episodes_dir.mkdir(parents=True)
    for i in range(n):
        write_synthetic_episode(ws.episodes_dir / f"ep{i}.mcap", seed=i, num_steps=steps + i, success=i != 1)
    index_workspace(root)
    create_split(root, "s", "", val_frac=0.0)
    return root


@pytest.fixture(scope="session")
def exported_template(tmp_path_factory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("lerobot")
    ws = make_split_workspace(base / "ws")
    export_lerobot(ws, "s", base / "ds", part="all", video="images", progress=False)
    return ws, base / "ds"


@pytest.fixture(scope="session")
def sim_video_export(tmp_path_factory) -> tuple[Path, Path]:
    """(workspace, its h264 export): two short mug-in-bin episodes rendered by the sim at 64x48, camera
    frames as a real scene gives them (a codec's loss on noise textures says nothing about cameras)."""
    from dataclasses import replace

    from sim.config import EpisodeConfig
    from sim.episode import run_episode
    from sim.model import SceneConfig

    base = tmp_path_factory.mktemp("lerobot-video")
    ws = Workspace(base / "ws")
    ws.episodes_dir.mkdir(parents=True)
    cfg = EpisodeConfig(scene=replace(SceneConfig(), width=64, height=48), max_steps=12)
    for seed in (0, 1):
        run_episode("mug-in-bin", seed, "robot", cfg, ws.episodes_dir / f"sim{seed}.mcap")
    index_workspace(ws.root)
    create_split(ws.root, "v", "", val_frac=0.0)
    export_lerobot(ws.root, "v", base / "ds", part="all", progress=False)  # the default: h264
    return ws.root, base / "ds"


@pytest.fixture
def exported(exported_template, tmp_path) -> tuple[Path, Path]:
    """(source workspace, a private copy of its exported dataset)."""
    ws, ds = exported_template
    shutil.copytree(ds, tmp_path / "ds")
    return ws, tmp_path / "ds"
