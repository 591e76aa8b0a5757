"""GHOST vs DP inference time per executed step, without a long training:
``python -m bench.inference [--trials 3] [--max-steps 48]``.

The latency of a forward pass does not depend on what the weights learned, so each model (π_hi,
π_lo, DP) is built at its CPU preset with seeded initial weights, its normalisation statistics
taken from a few recorded sim demonstrations, and saved as a run that loads like any trained one
(:func:`seeded_run`). Then :func:`training.eval.latency.measure_latency` (what ``make experiment``
runs on trained runs) alternates GHOST and DP rollouts in the simulator, one warm-up of each
discarded: per executed step = the time of π_hi's and π_lo's calls (or DP's) over a rollout,
preprocessing included, divided by the steps executed, as the rollout re-plans every
``action_horizon`` steps. Prints the figures; never asserts on them.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class InferenceSizes:
    """The rollouts measured: ``trials`` per method after one warm-up, ``max_steps`` each, at
    ``width`` x ``height`` (the cameras' render size; the models resize to their preset's inputs)."""

    trials: int = 3
    max_steps: int = 48
    width: int = 160
    height: int = 120
    episodes: int = 2  # recorded demos the statistics come from


QUICK = InferenceSizes(trials=1, max_steps=16, width=64, height=48, episodes=1)


def demo_workspace(root: Path, episodes: int, width: int, height: int) -> tuple[Path, str]:
    """``episodes`` recorded robot demos of the latency task, indexed, in one split."""
    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.catalog.splits import create_split
    from sim.record import RecordJob, record_episodes
    from training.eval.experiment import HUMAN_TASK

    record_episodes(RecordJob(HUMAN_TASK, "robot", episodes, 0, root, width=width, height=height), progress=False)
    index_workspace(root)
    create_split(root, "demos", "true", val_frac=0.0, seed=0)
    return root, "demos"


def seeded_run(ws: Path, method_name: str, split: str, seed: int = 0) -> Path:
    """A run folder of ``method_name`` at its CPU preset: the model's seeded initial weights (step 0)
    and the split's normalisation statistics, in the checkpoint format ``load_policy`` reads."""
    import torch

    from training import runs as R
    from training.data import split_episodes
    from training.registry import get_method
    from training.train_config import TrainConfig
    from training.trainer import make_datasets

    m = get_method(method_name)
    cfg = m.make_config("cpu")
    obj, eps = split_episodes(ws, split)
    train_ds, _ = make_datasets(m, cfg, TrainConfig(), ws, eps, False)
    stats = train_ds.stats() if hasattr(train_ds, "stats") else {}
    torch.manual_seed(seed)
    model = m.model(cfg, stats)  # type: ignore[misc]
    run_id = f"{method_name}-seeded-{seed}"
    run_dir = R.runs_dir(ws) / run_id
    info = {"format": R.RUN_FORMAT, "run_id": run_id, "method": m.name, "split": split, "preset": "cpu",
            "config": cfg.to_dict(), "preprocess": m.preprocess(cfg).to_dict(), "status": "seeded", "steps": 0}  # type: ignore[misc]
    R.write_run(run_dir, info)
    R.save_checkpoint(run_dir, 0, {**{k: info[k] for k in ("format", "method", "run_id", "config", "preprocess")},
                                   "step": 0, "stats": stats, "model": model.state_dict(),
                                   "split": {"name": split, "manifest_sha256": obj.manifest_sha256}})
    return run_dir


def bench(root: Path, z: InferenceSizes = InferenceSizes(), seed: int = 0) -> Any:
    """:class:`training.eval.latency.Latency` of the protocol's two latency sides (the eval rows
    marked ``latency="measured"`` / ``"baseline"``: GHOST against DP), each run they name seeded."""
    from training.eval.config import EvalSpec, RolloutConfig
    from training.eval.experiment import HUMAN_TASK, protocol_rows
    from training.eval.latency import measure_latency

    ws, split = demo_workspace(root / "ws", z.episodes, z.width, z.height)
    cfg = RolloutConfig(max_steps=z.max_steps, width=z.width, height=z.height)
    sides = {e.latency: m for m, e in protocol_rows().values() if e.latency}
    runs: dict[str, str] = {}  # the method of a run -> its seeded run folder
    specs = []
    for side in ("measured", "baseline"):
        m = sides[side]
        for want in (m.eval_runs or {}).values():
            runs.setdefault(want, str(seeded_run(ws, want, split, seed)))
        specs.append(EvalSpec(m.name, {role: runs[want] for role, want in (m.eval_runs or {}).items()}, rollout=cfg))
    return measure_latency(ws, specs[0], specs[1], HUMAN_TASK, z.trials, seed, cfg, root / "latency")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    d = InferenceSizes()
    ap.add_argument("--trials", type=int, default=d.trials, help="rollouts per method after the warm-up")
    ap.add_argument("--max-steps", type=int, default=d.max_steps, help="executed steps per rollout")
    ap.add_argument("--image-size", default=f"{d.width}x{d.height}", help="WxH the rollouts render")
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.image_size.split("x"))
    root = Path(tempfile.mkdtemp(prefix="ghost-bench-inference-"))
    try:
        print(bench(root, InferenceSizes(args.trials, args.max_steps, w, h)).text())
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
