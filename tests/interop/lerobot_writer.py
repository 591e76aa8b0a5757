"""Runs INSIDE the LeRobot venv (tools/lerobot_venv.sh): writes a small ALOHA-shaped dataset with
LeRobot's own API (``create``, ``add_frame``, ``save_episode``, ``finalize``) and the values it added
as JSON, for tests/interop/test_lerobot_reader.py.

    python lerobot_writer.py DATASET_ROOT OUT.json [VIDEO_DATASET_ROOT VIDEO_OUT.json]

The second pair: frames as LeRobot's own mp4 (its default codec), 64x48 (SVT-AV1's smallest is 64 wide),
and what LeRobotDataset then decodes written to OUT.npz (``frames``, (N, H, W, 3) uint8, round(255 x)).
"""

from __future__ import annotations

import json
import sys

import numpy as np
from lerobot_reader import stub_torchvision

T, EPISODES = 20, 2


def main(root: str, out: str, video: bool) -> None:
    stub_torchvision()
    H, W = (48, 64) if video else (24, 32)
    from ledataset.datasets.lerobot_dataset import LeRobotDataset

    names = [f"{s}_{j}" for s in ("left", "right") for j in ("waist", "shoulder", "elbow", "forearm_roll",
                                                              "wrist_angle", "wrist_rotate", "gripper")]
    features = {
        "observation.state": {"dtype": "float32", "shape": (14,), "names": names},
        "action": {"dtype": "float32", "shape": (14,), "names": names},
        "observation.images.top": {"dtype": "video" if video else "image", "shape": (H, W, 3), "names": ["height", "width", "channels"]},
    }
    ds = LeRobotDataset.create("test/aloha", fps=50, features=features, root=root, robot_type="aloha",
                               use_videos=video)
    rng = np.random.default_rng(1)
    added: dict[str, list] = {"state": [], "action": [], "frames": [], "task": []}
    yy, xx = np.mgrid[0:H, 0:W]
    for e in range(EPISODES):
        task = ["insert the peg", "pick up the cube"][e]
        for k in range(T):
            state = np.zeros(14, dtype=np.float32)
            state[7:13] = rng.normal(0, 0.2, 6)
            state[13] = 0.1 if 6 + e <= k < 14 else 0.9  # the normalised gripper closes, then opens
            action = (state + rng.normal(0, 0.01, 14)).astype(np.float32)
            frame = np.stack([xx * 6 + k, yy * 8, np.full_like(xx, 60 * e + k)], -1).astype(np.uint8)
            ds.add_frame({"observation.state": state, "action": action, "observation.images.top": frame,
                          "task": task})
            added["state"].append(state.tolist())
            added["action"].append(action.tolist())
            added["frames"].append(frame.tolist())
            added["task"].append(task)
        ds.save_episode()
    ds.finalize()
    with open(out, "w", encoding="utf-8") as fh:
        json.dump(added, fh)
    if video:
        import torch

        back = LeRobotDataset("test/aloha", root=root)
        frames = [torch.round(back[i]["observation.images.top"] * 255).to(torch.uint8).permute(1, 2, 0).numpy()
                  for i in range(len(back))]
        np.savez(out[: -len(".json")] + ".npz", frames=np.stack(frames))


if __name__ == "__main__":  # one run for both: its start-up (torch, datasets, LeRobot) is most of its time
    main(sys.argv[1], sys.argv[2], False)
    if len(sys.argv) > 3:
        main(sys.argv[3], sys.argv[4], True)
