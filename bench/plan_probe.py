"""Does MimicPlay's planner plan? Its waypoints against predictors that ignore the input.

``python -m bench.plan_probe --run RUN -w W [--part val] [--samples 384] [--seed 0]`` loads a
stage-``high`` MimicPlay run, draws ``--samples`` samples (seeded) of its split's ``--part`` and
prints, in metres (mean over the 10 future grasp-centre waypoints, then median and mean over samples):

- the waypoints of the planner's top-weight GMM mode (what the trainer's ``waypoint_err_m`` logs),
  and of the mode nearest the truth (what the NLL rewards);
- *standing still*: every waypoint at the gripper's current position;
- *a constant offset*: the gripper's position plus the mean future offset of the split's
  **training** part (one offset per waypoint index, no image, no instruction);
- the plan itself: its per-dimension standard deviation across the samples against its norm (a
  plan that barely varies carries nothing to the low level, which sees the task only through it).

A planner no better than the constant offset has learned no input-dependent plan.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from ghost_logs.errors import GhostError


def probe(run: str, workspace: str, part: str = "val", samples: int = 384, seed: int = 0) -> dict[str, float]:
    import torch

    from training.data import collate, split_episodes
    from training.registry import DataRequest, get_method
    from training.runs import load_policy

    if samples < 1:
        raise GhostError(f"--samples must be >= 1, got {samples}")
    pol = load_policy(run, workspace)
    if pol.method != "mimicplay" or pol.config.stage != "high":
        raise GhostError(f"{run}: not a MimicPlay stage-'high' run (a planner); pass the planner's run id")
    _, episodes = split_episodes(workspace, pol.split)
    train, val = get_method("mimicplay").datasets(pol.config, DataRequest(episodes, workspace, 5, False))
    data = {"train": train, "val": val}[part]
    for name, ds in ((part, data), ("train", train)):  # the train part also fits the constant offset
        if ds is None or len(ds) == 0:
            raise GhostError(f"{run}: split {pol.split!r} has no {name} samples")
    rng = np.random.default_rng(seed)

    def draw(ds, n):  # noqa: ANN001, ANN202
        return [ds[int(i)] for i in rng.choice(len(ds), size=min(n, len(ds)), replace=False)]

    offset = np.mean([np.asarray(s["waypoints"]) - np.asarray(s["gripper"])[None, :3] for s in draw(train, 2048)], 0)
    top, near, still, const, plans = [], [], [], [], []
    chosen = draw(data, samples)
    with torch.no_grad():
        for b in range(0, len(chosen), 64):
            batch = collate(chosen[b:b + 64])
            plan = pol.model.plan(batch)
            log_pi, mu, _ = pol.model.gmm(plan, batch["gripper"][:, :3])
            wp = batch["waypoints"]                                          # (B, W, 3) m
            modes = mu.view(len(mu), mu.shape[1], -1, 3)                     # (B, M, W, 3) m
            top.append((modes[torch.arange(len(mu)), log_pi.argmax(-1)] - wp).norm(dim=-1).mean(1))
            near.append((modes - wp[:, None]).norm(dim=-1).mean(-1).min(1).values)
            g = batch["gripper"][:, None, :3]
            still.append((g - wp).norm(dim=-1).mean(1))
            const.append((g + torch.as_tensor(offset) - wp).norm(dim=-1).mean(1))
            plans.append(plan)
    p = torch.cat(plans)
    out = {"samples": float(len(chosen))}
    for name, xs in (("top_mode", top), ("nearest_mode", near), ("standing_still", still), ("constant_offset", const)):
        x = torch.cat(xs).double()
        out[f"{name}_median_m"], out[f"{name}_mean_m"] = float(x.median()), float(x.mean())
    out["plan_dim_std"], out["plan_norm"] = float(p.std(0).mean()), float(p.norm(dim=1).mean())
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True, help="a MimicPlay stage-'high' run (id or folder)")
    ap.add_argument("-w", "--workspace", required=True)
    ap.add_argument("--part", choices=("val", "train"), default="val")
    ap.add_argument("--samples", type=int, default=384)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    try:
        r = probe(args.run, args.workspace, args.part, args.samples, args.seed)
    except GhostError as exc:
        print(f"plan_probe: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("plan_probe: interrupted; nothing was written", file=sys.stderr)
        return 130
    print(f"{int(r['samples'])} {args.part} samples; waypoint error, median / mean (m):")
    for name in ("top_mode", "nearest_mode", "standing_still", "constant_offset"):
        print(f"  {name.replace('_', ' '):16s} {r[name + '_median_m']:.3f} / {r[name + '_mean_m']:.3f}")
    print(f"plan: per-dimension std across samples {r['plan_dim_std']:.4f}, norm {r['plan_norm']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
