"""``torchrun --nproc_per_node 2`` (gloo, CPU) trains through the same entry point as one process,
and two ranks with batch b give the same losses as one process with batch 2b: π_hi, and the
diffusion policies, whose noise, diffusion step and crop are drawn per sample from its seed.
``--log`` under torchrun: rank 0 alone writes the events, the mean loss over the ranks."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import polars as pl
import pytest

from ghost_logs.workspace import RunLayout
from tests.training.train_fixtures import TINY_LO, tiny_hi, workspace  # noqa: F401
from training.runs import list_runs, load_checkpoint

NO_RANDOMNESS = {
    "hi": {**tiny_hi().to_dict(), "token_drop_p": [1.0, 0.0, 0.0], "gripper_noise": {"p": 0.0},
           "image_aug": {"crop_p": 0.0, "jitter_p": 0.0, "grayscale_p": 0.0, "blur_p": 0.0}},
    # crops stay on: they are drawn per sample, so they must match across ranks too
    # MimicPlay's planner: its KL term compares Gaussians fitted to each rank's own batch, so it is
    # off here (a rank's half batch gives another fit than the whole batch).
    "mimicplay": {"hi": {**tiny_hi().to_dict(), "token_drop_p": [1.0, 0.0, 0.0], "gripper_noise": {"p": 0.0},
                         "image_aug": {"crop_p": 0.0, "jitter_p": 0.0, "grayscale_p": 0.0, "blur_p": 0.0}},
                  "kl_weight": 0.0, "warmup_steps": 1},
    "dp": {**TINY_LO, "crop_frac": 0.9},
    "lo": {**TINY_LO, "crop_frac": 0.9, "heatmap_mode": "argmin"},
}


def _ghost(args: list[str], nproc: int, cwd: Path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    pre = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={nproc}"] if nproc > 1 else [sys.executable]
    out = subprocess.run([*pre, "-m", "ghost_logs.cli.main", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]


@pytest.mark.slow
@pytest.mark.parametrize("method", ["hi", "dp", "lo", "mimicplay"])
def test_two_ranks_match_one_process_with_twice_the_batch(workspace, tmp_path: Path, method: str) -> None:  # noqa: F811
    split = "all" if method in ("hi", "mimicplay") else "robot"
    base = [a for k, v in NO_RANDOMNESS[method].items() if k != "batch_size" for a in ("--set", f"{k}={json.dumps(v)}")]
    common = ["train", method, "--split", split, "-w", str(workspace), "--steps", "2", "--quiet",
              "--train-set", "log_every=1", "--train-set", "eval_every=100", "--train-set", "save_every=2"]
    before = {r["run_id"] for r in list_runs(workspace)}
    log = []
    if method == "hi":  # only rank 0 writes events (torchrun's own parser takes --log for its --log-dir: --loggers)
        log = ["--loggers", "tensorboard"]
    _ghost([*common, *base, "--set", "batch_size=2", *log], 2, tmp_path)
    mid = {r["run_id"] for r in list_runs(workspace)}
    _ghost([*common, *base, "--set", "batch_size=4"], 1, tmp_path)
    after = {r["run_id"] for r in list_runs(workspace)}
    (ddp_id,), (one_id,) = mid - before, after - mid
    runs = {r["run_id"]: Path(r["path"]) for r in list_runs(workspace)}
    info = json.loads(RunLayout(runs[ddp_id]).config_path.read_text())
    assert info["world_size"] == 2 and info["status"] == "finished"
    la = pl.read_parquet(RunLayout(runs[ddp_id]).metrics_path)["loss"].to_list()
    lb = pl.read_parquet(RunLayout(runs[one_id]).metrics_path)["loss"].to_list()
    assert len(la) == len(lb) == 2
    # identical up to float summation order (the step-2 loss after one DDP vs one plain update)
    assert la == pytest.approx(lb, rel=1e-5, abs=1e-6)
    # (weights are not compared: Adam's first update is ~lr * sign(grad), so a gradient element
    # near zero flips with summation order; the step-2 loss already depends on the step-1 update.)
    assert load_checkpoint(runs[ddp_id], 2)["world_size"] == 2
    if log:
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

        assert len(list((runs[ddp_id] / "tensorboard").glob("events.out.tfevents.*"))) == 1
        acc = EventAccumulator(str(runs[ddp_id] / "tensorboard"))
        acc.Reload()
        assert [e.value for e in acc.Scalars("loss")] == pytest.approx(la, rel=1e-6)
