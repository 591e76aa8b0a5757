"""Runs INSIDE the LeRobot venv (tools/lerobot_venv.sh), not the project's: loads a dataset with
LeRobot's own ``LeRobotDataset`` and writes what it read as JSON, for tests/interop/test_lerobot_reader.py.

    python lerobot_reader.py DATASET_ROOT OUT.json [DATASET_ROOT OUT.json ...]

frames (uint8, round(255 x)) in OUT.npz beside each OUT.json; several datasets in one run share
its start-up (torch, datasets, LeRobot: most of a run's time).

torchvision is stubbed as in bench/lerobot_side.py (the PyPI build wants CUDA torch).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from lerobot_side import stub_torchvision  # noqa: E402


def main(root: str, out: str) -> None:
    stub_torchvision()
    from ledataset.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("ghost/export", root=root)
    items = [ds[i] for i in range(len(ds))]
    cams = [k for k, v in ds.features.items() if k.startswith("observation.images.")]
    result = {
        "len": len(ds), "num_episodes": ds.num_episodes, "fps": ds.fps,
        "features": {k: {"dtype": v["dtype"], "shape": list(v["shape"])} for k, v in ds.features.items()},
        **{k: [it[k].tolist() for it in items] for k in ("observation.state", "action", "episode_index",
                                                         "frame_index", "index", "observation.keypoints")},
        "task": [it["task"] for it in items],
        "dtypes": {k: str(items[0][k].dtype) for k in ("observation.state", "action", "observation.keypoints")},
        "video_backend": ds.video_backend, "video_keys": list(ds.meta.video_keys),
    }
    # frames back to uint8 as a LeRobot user would: round(255 * x); (N, H, W, 3)
    arrays = {f"frames/{c}": np.stack([_uint8(it[c]) for it in items]) for c in cams}
    f = 1.0 / ds.fps
    videos = list(ds.meta.video_keys)
    dt = LeRobotDataset("ghost/export", root=root, delta_timestamps={"action": [-f, 0.0, f], "observation.state": [-f, 0.0],
                                                                     **{c: [-f, 0.0] for c in videos}})
    dits = [dt[i] for i in range(len(dt))]
    result["delta"] = [{"index": i, "action": d["action"].tolist(), "action_is_pad": d["action_is_pad"].tolist(),
                        "state": d["observation.state"].tolist(), **{f"{c}_is_pad": d[f"{c}_is_pad"].tolist() for c in videos}}
                       for i, d in enumerate(dits)]
    for c in videos:  # (N, 2, H, W, 3): the previous and the current frame
        arrays[f"delta/{c}"] = np.stack([np.stack([_uint8(x) for x in d[c]]) for d in dits])
    np.savez(out[: -len(".json")] + ".npz", **arrays)
    with open(out, "w", encoding="utf-8") as fh:
        json.dump(result, fh)


def _uint8(chw: torch.Tensor) -> np.ndarray:
    return torch.round(chw * 255).to(torch.uint8).permute(1, 2, 0).numpy()


if __name__ == "__main__":
    for k in range(1, len(sys.argv), 2):
        main(sys.argv[k], sys.argv[k + 1])
