"""Held-out action error of a trained π_lo / DP run: ``python -m training.policies.diffusion.evaluate
--run RUN -w W --split NAME [--part val] [--stride 5] [--max-samples 256] [--seed 0]``.

For evenly spaced samples of the split's robot episodes (``--part``), DDIM-sample the 16-step
chunk and compare it with the recorded actions on the steps inside the episode: position error
(m, L2), rotation error (degrees, geodesic between the 6D rotations), gripper-opening error (m),
over the whole chunk and over the executed first ``n_action_steps``. Beside it the "hold still"
baseline (the current state repeated over the chunk), and the denoising loss with a fixed seed.
"""

from __future__ import annotations

import argparse
import json
import os
from typing import Any

import numpy as np
import torch

from ghost_logs.errors import GhostError, TrainingError


def _summary(prefix: str, pred: np.ndarray, true: np.ndarray, keep: np.ndarray, n_exec: int) -> dict[str, float]:
    from training.data import rotation_error_deg

    pos = np.linalg.norm(pred[..., :3] - true[..., :3], axis=-1)
    rot = rotation_error_deg(pred[..., 3:9], true[..., 3:9])
    grip = np.abs(pred[..., 9] - true[..., 9])
    ex = keep.copy()
    ex[:, n_exec:] = False
    return {
        f"{prefix}_pos_err_m_median": float(np.median(pos[keep])), f"{prefix}_pos_err_m_mean": float(pos[keep].mean()),
        f"{prefix}_rot_err_deg_median": float(np.median(rot[keep])), f"{prefix}_grip_err_m_median": float(np.median(grip[keep])),
        f"{prefix}_exec_pos_err_m_median": float(np.median(pos[ex])), f"{prefix}_exec_rot_err_deg_median": float(np.median(rot[ex])),
    }


@torch.no_grad()
def heldout_action_errors(run: str, workspace: str | os.PathLike[str], split: str, part: str = "val", stride: int = 5,
                          max_samples: int = 256, seed: int = 0, step: int | None = None, batch: int = 32,
                          progress: bool = True) -> dict[str, Any]:
    from dataclasses import replace

    from training.data import LoDataConfig, LoDataset, collate, split_episodes
    from training.runs import load_policy

    lp = load_policy(run, workspace, step=step)
    if lp.method not in ("lo", "dp"):
        raise TrainingError(f"run {run} is a {lp.method!r} run: held-out action errors are for 'lo' and 'dp' runs")
    cfg = lp.config
    _, episodes = split_episodes(workspace, split)
    eps = [e for e in episodes if (part == "all" or e.part == part) and e.is_robot]
    if not eps:
        raise TrainingError(f"split {split!r} has no robot episodes in part {part!r}")
    data = replace(LoDataConfig(obs_horizon=cfg.obs_horizon, chunk=cfg.horizon), stride=stride)
    ds = LoDataset(eps, lp.preprocess, workspace, data, progress)
    keys = np.unique(np.linspace(0, len(ds) - 1, min(len(ds), max_samples)).astype(int)).tolist()
    gen = torch.Generator().manual_seed(seed)
    preds, trues, holds, keeps, losses = [], [], [], [], []
    for s in range(0, len(keys), batch):
        b = collate([ds[k] for k in keys[s : s + batch]])
        losses.append(float(lp.model(b, generator=gen)["loss"]) * len(b["step"]))
        preds.append(lp.model.predict_actions(b, generator=gen).numpy())
        trues.append(b["action"].numpy())
        holds.append(np.repeat(b["state"][:, -1:].numpy(), cfg.horizon, axis=1))
        keeps.append(~b["action_is_pad"].numpy())
    pred, true, hold, keep = (np.concatenate(x) for x in (preds, trues, holds, keeps))
    out: dict[str, Any] = {"run": lp.run_id, "step": lp.step, "split": split, "part": part, "samples": len(keys),
                           "episodes": len(eps), "denoising_loss": sum(losses) / len(keys)}
    out.update(_summary("policy", pred, true, keep, cfg.n_action_steps))
    out.update(_summary("hold", hold, true, keep, cfg.n_action_steps))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="run id or folder of a 'lo' or 'dp' run")
    p.add_argument("--workspace", "-w", required=True, help="workspace folder")
    p.add_argument("--split", required=True, help="split whose episodes are evaluated")
    p.add_argument("--part", default="val", choices=["val", "train", "all"], help="which part of the split")
    p.add_argument("--stride", type=int, default=5, help="every n-th step of each episode")
    p.add_argument("--max-samples", type=int, default=256, help="at most this many samples, evenly spaced")
    p.add_argument("--step", type=int, default=None, help="checkpoint step (default: the latest)")
    p.add_argument("--seed", type=int, default=0, help="seed of the DDIM noise and of the loss's noise")
    a = p.parse_args(argv)
    try:
        r = heldout_action_errors(a.run, a.workspace, a.split, a.part, a.stride, a.max_samples, a.seed, a.step)
    except GhostError as e:
        print(f"error: {e}")
        return 2
    print(json.dumps(r, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
