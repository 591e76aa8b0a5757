"""Runs INSIDE LeRobot's venv (tools/lerobot_venv.sh), not the project's: LeRobotDataset's samples/s
through a torch DataLoader, for ``bench.lerobot_loader``. Prints one JSON line.

    python bench/lerobot_side.py ROOT --batch B --workers W --batches N --shapes 2x16 1x1

A shape OBSxCHUNK: ``2x16``: π_lo-shaped samples (the previous and the current frame of every camera
and state, a 16-step action chunk, via ``delta_timestamps``); ``1x1``: single frames.

The PyPI torchvision wants CUDA torch, and LeRobot imports it at module load but needs only
``transforms.ToTensor`` on the image path: :func:`stub_torchvision` stands in for it (frames then
come as LeRobot documents them, (C, H, W) float32 in [0, 1]).
"""

from __future__ import annotations

import argparse
import importlib.machinery
import json
import sys
import time
import types

import numpy as np
import torch


def stub_torchvision() -> None:
    class ToTensor:
        def __call__(self, img: object) -> torch.Tensor:
            a = np.asarray(img)
            t = torch.from_numpy(a.copy()).float() / 255.0 if a.dtype == np.uint8 else torch.from_numpy(a.astype(np.float32))
            return t.permute(2, 0, 1) if t.ndim == 3 else t[None]

    class Transform(torch.nn.Module):
        pass

    tv, tr = types.ModuleType("torchvision"), types.ModuleType("torchvision.transforms")
    v2, fn = types.ModuleType("torchvision.transforms.v2"), types.ModuleType("torchvision.transforms.v2.functional")
    tr.ToTensor, v2.Transform, v2.functional, tr.v2, tv.transforms = ToTensor, Transform, fn, v2, tr
    tv.set_video_backend = lambda backend: None
    for m in (tv, tr, v2, fn):  # `datasets` asks importlib.util.find_spec("torchvision"), which wants a spec
        m.__spec__ = importlib.machinery.ModuleSpec(m.__name__, None)
        sys.modules[m.__name__] = m


def delta_timestamps(meta: object, obs: int, chunk: int) -> dict[str, list[float]] | None:
    """π_lo's shape in LeRobot's terms: ``obs`` frames/states ending now, ``chunk`` actions from now."""
    if obs == 1 and chunk == 1:
        return None
    f = 1.0 / meta.fps
    past = [(k - obs + 1) * f for k in range(obs)]
    return {"observation.state": past, **{c: past for c in meta.camera_keys}, "action": [k * f for k in range(chunk)]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("root")
    ap.add_argument("--batch", type=int, required=True)
    ap.add_argument("--workers", type=int, required=True)
    ap.add_argument("--batches", type=int, required=True)
    ap.add_argument("--shapes", nargs="+", default=["2x16", "1x1"])
    args = ap.parse_args()
    stub_torchvision()
    from ledataset.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("ghost/bench", root=args.root)
    out = {"backend": None, "videos": list(meta.video_keys), "samples_per_s": {}}
    for shape in args.shapes:
        obs, chunk = (int(x) for x in shape.split("x"))
        ds = LeRobotDataset("ghost/bench", root=args.root, delta_timestamps=delta_timestamps(meta, obs, chunk))
        out["backend"] = ds.video_backend
        out["samples_per_s"][shape] = rate(ds, args.batch, args.workers, args.batches)
    print(json.dumps(out))


def rate(ds: torch.utils.data.Dataset, batch: int, workers: int, batches: int) -> float:
    """Samples/s of ``batches`` shuffled batches after one warm-up batch (workers started, decoders opened)."""
    loader = torch.utils.data.DataLoader(ds, batch_size=batch, num_workers=workers, shuffle=True, drop_last=True,
                                         generator=torch.Generator().manual_seed(0), persistent_workers=workers > 0)
    it = iter(loader)
    next(it)
    t = time.perf_counter()
    for _ in range(batches):
        try:
            next(it)
        except StopIteration:
            it = iter(loader)
            next(it)
    return batches * batch / (time.perf_counter() - t)


if __name__ == "__main__":
    main()
