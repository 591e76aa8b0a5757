"""Our loader against LeRobot's on the same episodes: ``python -m bench.lerobot_loader [--quick]``.

Sim episodes (mug-in-bin; ``--quick``: synthetic ones; no depth in the export) are exported with ``ghost export lerobot``
(default ``--video h264``); then, with the same batch size, worker count and number of batches:

- ours: ``training.data.LoDataset`` (frames from the frame cache, built once before timing)
  through a torch ``DataLoader``;
- theirs: ``LeRobotDataset`` on the exported folder through a torch ``DataLoader``, run in LeRobot's
  own venv (tools/lerobot_venv.sh) as a subprocess (``bench/lerobot_side.py``),

for π_lo-shaped samples (the previous and the current frame of every camera and state, a 16-step
action chunk: LeRobot's ``delta_timestamps``) and for single frames. Each side runs ``repeats``
times, interleaved; the best is kept. Samples/s printed; no assertion.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SIDE = Path(__file__).with_name("lerobot_side.py")
SHAPES = {"π_lo-shaped samples (2 obs steps + 16-action chunk)": (2, 16), "single frames": (1, 1)}


@dataclass(frozen=True)
class LoaderSizes:
    episodes: int
    hw: tuple[int, int]     # (H, W) of the sim's cameras
    max_steps: int
    sim: bool               # record with the sim (camera frames as a scene gives them); else synthetic episodes
    batch: int
    workers: int
    batches: int
    repeats: int


FULL = LoaderSizes(episodes=4, hw=(120, 160), max_steps=100, sim=True, batch=32, workers=2, batches=20, repeats=2)
QUICK = LoaderSizes(episodes=1, hw=(48, 64), max_steps=16, sim=False, batch=4, workers=0, batches=2, repeats=1)


def lerobot_venv() -> Path | None:
    """LeRobot's venv when built (a stamp file marks a finished build), else None."""
    venv = Path(os.environ.get("LEROBOT_VENV", ROOT / ".cache" / "lerobot-venv"))
    return venv if any(venv.glob(".built-*")) else None


def reader_env(venv: Path, hf_home: Path) -> dict[str, str]:
    """The environment LeRobot's reader runs in: offline, its own HF cache, torchcodec's FFmpeg found."""
    env = {**os.environ, "HF_HOME": str(hf_home), "HF_HUB_OFFLINE": "1"}
    libs = venv / "ffmpeg-libs"  # PyAV's FFmpeg under the sonames torchcodec links (tools/lerobot_venv.sh)
    env["LD_LIBRARY_PATH"] = os.pathsep.join([str(libs), env.get("LD_LIBRARY_PATH", "")])
    env.pop("PYTHONPATH", None)  # the project's packages must not shadow the venv's
    return env


def sim_split(root: Path, z: LoaderSizes) -> tuple[Path, str]:
    """``z.episodes`` mug-in-bin episodes (seeds 0..) recorded by the sim (or synthetic ones: ``--quick``),
    indexed, frozen into split ``bench``."""
    from dataclasses import replace

    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.catalog.splits import create_split
    from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode
    from ghost_logs.workspace import Workspace
    from sim.config import EpisodeConfig
    from sim.episode import run_episode
    from sim.model import SceneConfig

    ws = Workspace(root)
    ws.episodes_dir.mkdir(parents=True)
    h, w = z.hw
    cfg = EpisodeConfig(scene=replace(SceneConfig(), width=w, height=h), max_steps=z.max_steps)
    for seed in range(z.episodes):
        if z.sim:
            run_episode("mug-in-bin", seed, "robot", cfg, ws.episodes_dir / f"b{seed}.mcap")
        else:
            write_synthetic_episode(ws.episodes_dir / f"b{seed}.mcap", seed=seed, num_steps=z.max_steps,
                                    cameras=default_cameras(w, h))
    index_workspace(root)
    create_split(root, "bench", "", val_frac=0.0)
    return root, "bench"


def ours_dataset(ws: Path, split: str, obs: int, chunk: int) -> object:
    """LoDataset over the split at the recorded size (no resize), RGB only as LeRobot hands out."""
    from ghost_logs.log.reader import EpisodeReader
    from training.data import LoDataConfig, LoDataset, split_episodes
    from training.preprocess import PreprocessConfig

    _, eps = split_episodes(ws, split)
    with EpisodeReader(eps[0].path) as r:
        cams = tuple(r.cameras)
        hw = (r.cameras[cams[0]].height, r.cameras[cams[0]].width)
    pre = PreprocessConfig(cameras=cams, image_hw=hw, patch_px=0, depth_cameras=())
    return LoDataset(eps, pre, ws, LoDataConfig(obs_horizon=obs, chunk=chunk, images=("rgb",)), progress=False)


def ours_rate(ds: object, z: LoaderSizes) -> float:
    """Samples/s of ``z.batches`` shuffled batches after one warm-up batch."""
    import time

    import torch

    from training.data import collate

    loader = torch.utils.data.DataLoader(ds, batch_size=z.batch, num_workers=z.workers, shuffle=True, drop_last=True,
                                         collate_fn=collate, generator=torch.Generator().manual_seed(0),
                                         persistent_workers=z.workers > 0)
    it = iter(loader)
    next(it)
    t = time.perf_counter()
    for _ in range(z.batches):
        try:
            next(it)
        except StopIteration:
            it = iter(loader)
            next(it)
    return z.batches * z.batch / (time.perf_counter() - t)


def theirs_rates(venv: Path, dataset: Path, z: LoaderSizes, hf_home: Path) -> dict:
    """LeRobotDataset's samples/s per shape ``"OBSxCHUNK"``, in one run of its venv's Python."""
    cmd = [str(venv / "bin" / "python"), str(SIDE), str(dataset), "--batch", str(z.batch), "--workers",
           str(z.workers), "--batches", str(z.batches), "--shapes", *(f"{o}x{c}" for o, c in SHAPES.values())]
    proc = subprocess.run(cmd, env=reader_env(venv, hf_home), capture_output=True, text=True, timeout=1200)
    if proc.returncode != 0:
        raise RuntimeError(f"LeRobotDataset run failed: {proc.stderr.strip().splitlines()[-1:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def export_psnr_db(ws: Path, dataset: Path) -> tuple[float, float]:
    """Mean and min PSNR (dB) over every frame of every camera: the export's mp4 decoded with PyAV
    against the episode files' own frames."""
    import cv2
    import numpy as np
    import pandas as pd

    from ghost_logs.errors import GhostError
    from ghost_logs.interop.lerobot import layout as L
    from ghost_logs.interop.lerobot.video import read_frames
    from ghost_logs.log.reader import EpisodeReader
    from ghost_logs.workspace import Workspace

    eps = pd.read_parquet(dataset / L.EPISODES)
    lines = [json.loads(x) for x in (dataset / L.GHOST_EPISODES).read_text().splitlines()]
    psnr = []
    for line, (_, ep) in zip(lines, eps.iterrows(), strict=True):
        with EpisodeReader(Workspace(ws).resolve(line["source_path"])) as r:
            steps = list(r.iter_steps())
        for cam in steps[0].color:
            k = f"videos/observation.images.{cam}"
            mp4 = dataset / L.VIDEO_PATH.format(video_key=f"observation.images.{cam}", chunk_index=ep[f"{k}/chunk_index"],
                                                file_index=ep[f"{k}/file_index"])
            frames = read_frames(mp4, float(ep[f"{k}/from_timestamp"]), len(steps), r.record.info.fps, GhostError, "")
            psnr += [cv2.PSNR(s.color[cam], f) for s, f in zip(steps, frames, strict=True)]
    return float(np.mean(psnr)), float(np.min(psnr))


def bench(z: LoaderSizes, tmp: Path) -> dict[str, dict]:
    """Per shape: ours and theirs (samples/s, best of ``z.repeats``), or the reason theirs is missing."""
    from ghost_logs.interop.lerobot.export import export_lerobot

    venv = lerobot_venv()
    ws, split = sim_split(tmp / "ws", z)
    dataset = tmp / "lerobot"
    export_lerobot(ws, split, dataset, part="all", depth=False, progress=False)  # the default codec
    psnr = export_psnr_db(ws, dataset)
    # building the datasets fills the frame cache (untimed), as every epoch after the first finds it
    ours_ds = {name: ours_dataset(ws, split, obs, chunk) for name, (obs, chunk) in SHAPES.items()}
    ours = dict.fromkeys(SHAPES, 0.0)
    theirs = dict.fromkeys(SHAPES, 0.0)
    backend = ""
    for _ in range(z.repeats):
        for name in SHAPES:
            ours[name] = max(ours[name], ours_rate(ours_ds[name], z))
        if venv is not None:
            r = theirs_rates(venv, dataset, z, tmp / "hf")
            backend = r["backend"]
            for name, (obs, chunk) in SHAPES.items():
                theirs[name] = max(theirs[name], r["samples_per_s"][f"{obs}x{chunk}"])
    note = (f"LeRobotDataset decodes with {backend}" if venv else
            "LeRobot's venv is not built (tools/lerobot_venv.sh): LeRobotDataset not measured")
    note += f"; export h264 PSNR {psnr[0]:.1f} dB mean, {psnr[1]:.1f} min"
    return {name: {"ours": ours[name], "theirs": theirs[name] if venv else None, "samples": len(ours_ds[name]),
                   "note": note} for name in SHAPES}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes (a smoke run)")
    args = ap.parse_args()
    z = QUICK if args.quick else FULL
    import shutil

    tmp = Path(tempfile.mkdtemp(prefix="ghost-bench-lerobot-"))
    try:
        r = bench(z, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"{z.episodes} sim episodes {z.hw[1]}x{z.hw[0]}, batch {z.batch}, {z.workers} workers, {z.batches} batches")
    for name, v in r.items():
        theirs = "—" if v["theirs"] is None else f"{v['theirs']:.1f}"
        ratio = "—" if not v["theirs"] else f"{v['ours'] / v['theirs']:.2f}"
        print(f"{name:40s} ours {v['ours']:8.1f}  LeRobotDataset {theirs:>8s}  ratio {ratio}  ({v['note']})")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
