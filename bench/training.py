"""Training speed: ``python -m bench.training [--workspace W --split S] [--steps 20] [--profile]``.

Prints (never asserts on them):

1. train steps/s and samples/s of every trainable method's model at its CPU preset (the
   registry's), measured on real batches from the split after a warm-up;
2. loader-only samples/s of each method's training dataset (``Method.datasets``): cold (the
   first epoch over the split with the frame cache emptied, so every episode is decoded and
   resized once) and cached (memory-mapped frames), against what the model consumes (its samples/s);
3. ``--profile``: where one π_hi training step spends its time (torch profiler, top ops).

Without ``--workspace`` it builds a synthetic workspace (160x120 RGB-D, 100-step episodes).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from ghost_logs.workspace import Workspace


def synthetic_workspace(root: Path, episodes: int = 6) -> tuple[Path, str]:
    from dataclasses import replace

    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.catalog.splits import create_split
    from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode

    eps = Workspace(root).episodes_dir
    eps.mkdir(parents=True)
    cams = default_cameras(160, 120)
    cams.append(replace(cams[0], name="wrist"))  # a third (fixed) camera: the diffusion presets read three
    for i in range(episodes):
        write_synthetic_episode(eps / f"e{i}.mcap", seed=i, num_steps=100, cameras=cams)
    index_workspace(root)
    create_split(root, "bench", "true", val_frac=0.2, seed=0)
    return root, "bench"


def loader_rate(make, n: int, batch: int) -> float:
    """Samples/s of building ``n`` batches of ``batch`` samples (collated to tensors)."""
    from training.data import collate

    ds = make()
    rng = np.random.default_rng(0)
    t = time.perf_counter()
    for _ in range(n):
        collate([ds[(int(i), int(i))] for i in rng.integers(0, len(ds), batch)])
    return n * batch / (time.perf_counter() - t)


def bench_loaders(ws: Path, split: str, batches: int) -> dict[str, dict[str, float]]:
    from training.data import split_episodes
    from training.registry import DataRequest, get_method, trainable

    _, eps = split_episodes(ws, split)
    out = {}
    for name in trainable():
        m = get_method(name)
        cfg = m.make_config("cpu")

        def make(m=m, cfg=cfg):
            return m.datasets(cfg, DataRequest([e for e in eps if e.part == "train"], ws, 5, False))[0]

        shutil.rmtree(Workspace.of(ws).frame_cache_dir, ignore_errors=True)
        t = time.perf_counter()
        ds = make()  # cold: decode + resize every frame into the cache
        cold_build = time.perf_counter() - t
        frames = sum(e.num_steps for e in ds.episodes)
        cached = loader_rate(make, batches, cfg.batch_size)
        # the first epoch pays the cache build once: its rate over the whole dataset
        first_epoch = len(ds) / (cold_build + len(ds) / cached)
        out[name] = {"cache_build_frames_per_s": frames / cold_build, "cached_samples_per_s": cached,
                     "cold_samples_per_s": first_epoch, "samples": len(ds)}
    return out


def _model_step(m, cfg, ws: Path, eps: list, n: int):
    """(train step on one batch, the first ``n`` collated batches of the training dataset, params)."""
    from training.data import collate
    from training.trainer import TrainConfig, _to, epoch_batches, make_datasets

    train_ds, _ = make_datasets(m, cfg, TrainConfig(), ws, eps, False)
    torch.manual_seed(0)
    stats = train_ds.stats() if hasattr(train_ds, "stats") else {}
    model = m.model(cfg, stats).train()
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    data = [collate([train_ds[k] for k in b]) for b in epoch_batches(train_ds, cfg.batch_size, 0, 0, 1, 0)[:n]]

    def step(b, model=model, opt=opt):
        loss = model(_to(b, "cpu"))["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()

    return step, data, sum(p.numel() for p in model.parameters() if p.requires_grad)


def bench_models(ws: Path, split: str, steps: int, profile: bool) -> dict[str, dict[str, float]]:
    from training.data import split_episodes
    from training.registry import get_method, trainable

    _, eps = split_episodes(ws, split)
    out = {}
    for name in trainable():
        m = get_method(name)
        cfg = m.make_config("cpu")
        step, data, params = _model_step(m, cfg, ws, eps, steps + 3)
        warm = min(3, len(data) - 1)  # a tiny split still times at least one step
        for b in data[:warm]:  # warm-up
            step(b)
        t = time.perf_counter()
        for b in data[warm:]:
            step(b)
        dt = (time.perf_counter() - t) / max(1, len(data) - warm)
        out[name] = {"step_ms": 1e3 * dt, "steps_per_s": 1 / dt, "samples_per_s": cfg.batch_size / dt,
                     "batch": cfg.batch_size, "trainable_params": params}
        if profile and name == trainable()[0]:
            from torch.profiler import ProfilerActivity
            from torch.profiler import profile as prof

            with prof(activities=[ProfilerActivity.CPU]) as p:
                step(data[min(3, len(data) - 1)])
            print(p.key_averages().table(sort_by="self_cpu_time_total", row_limit=12))
    return out


# Where a loader's time goes: the functions (by name, in training/) whose cumulative cProfile time
# makes each part of the split; none calls another's.
LOADER_PARTS = {
    "heatmaps": ("heatmaps_many", "heatmaps_for"),
    "patch points": ("patch_points",),
    "augmentation": ("crop_resize", "apply_photometric", "draw_photometric", "noisy_gripper"),
    "RGB to float": ("rgb_chw",),
    "gripper tokens": ("_gripper_tokens",),
    "per-sample seeding": ("_key",),
    "collate": ("collate",),
}


def loader_split(ds, keys: list[list[tuple[int, int]]]) -> dict[str, float]:
    """Fractions of building the batches ``keys`` spent in each of :data:`LOADER_PARTS` (cProfile,
    cumulative), "rest" the remainder (frame reads from the cache, sample assembly, stacking)."""
    import cProfile
    import pstats

    from training.data import collate

    prof = cProfile.Profile()
    t = time.perf_counter()
    prof.enable()
    for b in keys:
        collate([ds[k] for k in b])
    prof.disable()
    total = time.perf_counter() - t
    cum: dict[str, float] = {}
    for (file, _line, func), (_cc, _nc, _tt, ct, _callers) in pstats.Stats(prof).stats.items():
        if "/training/" in file.replace("\\", "/"):
            cum[func] = cum.get(func, 0.0) + ct
    out = {part: sum(cum.get(f, 0.0) for f in funcs) / total for part, funcs in LOADER_PARTS.items()}
    out["rest"] = max(0.0, 1.0 - sum(out.values()))
    return out


def split_note(split: dict[str, float]) -> str:
    """``"patch points 31%, augmentation 22%, ..."``, largest first, parts under 1% left out."""
    parts = sorted(((v, k) for k, v in split.items() if v >= 0.01 and k != "rest"), reverse=True)
    return ", ".join(f"{k} {100 * v:.0f}%" for v, k in parts) + f", rest (frame reads, assembly) {100 * split['rest']:.0f}%"


def bench_paired(ws: Path, split: str, steps: int, batches: int, rounds: int = 3) -> dict[str, dict[str, float]]:
    """Per method: its model's training step and its loader's cached batches (augmented keys),
    alternated over ``rounds`` rounds so a busy spell of a shared machine falls on both; then
    where the loader's time goes (:func:`loader_split`)."""
    from training.data import collate, split_episodes
    from training.registry import DataRequest, get_method, trainable

    _, eps = split_episodes(ws, split)
    rounds = max(1, min(rounds, steps, batches))
    out = {}
    for name in trainable():
        m = get_method(name)
        cfg = m.make_config("cpu")
        step, data, _ = _model_step(m, cfg, ws, eps, steps + 1)
        data = data if len(data) > 1 else data * 2  # a tiny split: time its one batch again
        ds = m.datasets(cfg, DataRequest([e for e in eps if e.part == "train"], ws, 5, False))[0]
        rng = np.random.default_rng(0)
        keys = [[(int(i), int(i)) for i in rng.integers(0, len(ds), cfg.batch_size)] for _ in range(batches + 1)]
        step(data[0])  # warm-up of both
        collate([ds[k] for k in keys[0]])
        t_model = t_loader = 0.0
        for r in range(rounds):
            t = time.perf_counter()
            for b in data[1 + r :: rounds]:
                step(b)
            t_model += time.perf_counter() - t
            t = time.perf_counter()
            for b in keys[1 + r :: rounds]:
                collate([ds[k] for k in b])
            t_loader += time.perf_counter() - t
        out[name] = {"model_samples_per_s": (len(data) - 1) * cfg.batch_size / t_model,
                     "loader_samples_per_s": batches * cfg.batch_size / t_loader,
                     "model_ms_per_step": 1e3 * t_model / (len(data) - 1), "split": loader_split(ds, keys[1:])}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workspace", type=Path, default=None, help="a workspace with a split (default: synthetic)")
    ap.add_argument("--split", default=None, help="split name in --workspace")
    ap.add_argument("--steps", type=int, default=20, help="timed training steps per model")
    ap.add_argument("--loader-batches", type=int, default=20, help="batches per loader measurement")
    ap.add_argument("--profile", action="store_true", help="print where one step of the first method spends its time")
    args = ap.parse_args()
    tmp = None
    if args.workspace is None:
        tmp = Path(tempfile.mkdtemp(prefix="ghost-bench-train-"))
        ws, split = synthetic_workspace(tmp)
    else:  # (the loader benchmark empties and rebuilds W/cache/frames)
        ws, split = args.workspace, args.split
    try:
        print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
        models = bench_models(ws, split, args.steps, args.profile)
        print(f"{'model':10s} {'batch':>5s} {'params':>9s} {'ms/step':>8s} {'steps/s':>8s} {'samples/s':>9s}")
        for k, v in models.items():
            print(f"{k:10s} {v['batch']:5d} {v['trainable_params']:9d} {v['step_ms']:8.1f} {v['steps_per_s']:8.2f} "
                  f"{v['samples_per_s']:9.1f}")
        loaders = bench_loaders(ws, split, args.loader_batches)
        print(f"{'loader':10s} {'cache build frames/s':>21s} {'cold samples/s':>15s} {'cached samples/s':>17s} "
              f"{'x model':>8s}")
        for k, v in loaders.items():
            need = models[k]["samples_per_s"]
            print(f"{k:10s} {v['cache_build_frames_per_s']:21.1f} {v['cold_samples_per_s']:15.1f} "
                  f"{v['cached_samples_per_s']:17.1f} {v['cached_samples_per_s'] / need:8.1f}")
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
