"""``ghost train --log tensorboard,wandb-offline``: every value of the run's metrics.parquet, at its
step, read back from the TensorBoard event files (TensorBoard's own EventAccumulator) and from the
offline W&B run (wandb's own reader of its transaction log, ``wandb leet inspect --json``); a
resumed run appends to both without a step twice; the loggers are saved in the run's config.json;
a config file's ``log:`` is read and a bad name, there or on the command line, is one line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from ghost_logs.workspace import RunLayout
from tests.cli.parsers import run_ghost
from tests.training.train_fixtures import make_workspace

YAML = """\
method: hi
split: all
log: tensorboard    # the command line's --log replaces it
config: {layers: 1, d_model: 32, heads: 2, vit_width: 16, pos_dim: 16, batch_size: 4, warmup_steps: 2,
         pre: {image_hw: [48, 64], patch_px: 16}}
train: {eval_every: 2, log_every: 1, save_every: 2, val_max_samples: 8}
"""


def _run_of(stdout: str) -> str:
    return next(line.split()[1].rstrip(":") for line in stdout.splitlines() if line.startswith("run "))


def _expected(run: Path) -> dict[str, dict[int, float]]:
    """metrics.parquet as {column: {step: value}}, the nulls (no validation at that step) left out."""
    df = pl.read_parquet(RunLayout(run).metrics_path)
    return {c: {s: v for s, v in zip(df["step"], df[c], strict=True) if v is not None}
            for c in df.columns if c != "step"}


def _tensorboard(run: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "tensorboard"), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def _wandb_records(run: Path) -> list[dict]:
    """Every record of every offline W&B session of the run, as wandb's inspector prints them."""
    wandb = str(Path(sys.executable).with_name("wandb"))
    records = []
    for f in sorted((run / "wandb").glob("offline-run-*/run-*.wandb")):
        out = subprocess.run([wandb, "leet", "inspect", "--json", str(f)], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr[-2000:]
        records += [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    return records


@pytest.mark.slow
def test_log_writes_the_parquet_metrics_to_tensorboard_and_wandb_and_a_resume_appends(tmp_path):
    ws = make_workspace(tmp_path / "ws", robot=2, human=1)
    (tmp_path / "run.yaml").write_text(YAML)
    first = run_ghost("train", "hi", "--config", "run.yaml", "-w", str(ws), "-q", "--steps", "2",
                      "--log", "tensorboard,wandb-offline", "--log", "tensorboard", cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    assert first.stderr == "", first.stderr[-2000:]  # wandb says nothing
    run = ws / "runs" / _run_of(first.stdout)
    again = run_ghost("train", "hi", "--resume", run.name, "-w", str(ws), "-q", "--steps", "4", cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-2000:]
    saved = json.loads(RunLayout(run).config_path.read_text())
    assert saved["log"] == ["tensorboard", "wandb-offline"] and saved["status"] == "finished"

    want = _expected(run)
    assert sorted(want["loss"]) == [1, 2, 3, 4] and sorted(want["val_loss"]) == [2, 4]
    tb = _tensorboard(run)
    assert tb.keys() == want.keys()
    for tag, events in tb.items():  # float32 in the event file
        assert [s for s, _ in events] == sorted(want[tag]), tag  # each step once, across both sessions
        assert [v for _, v in events] == [float(np.float32(want[tag][s])) for s, _ in events], tag

    records = _wandb_records(run)
    history = [r["history"]["item"] for r in records if r["type"] == "history"]
    got = {h["_step"]: {k: v for k, v in h.items() if not k.startswith("_")} for h in history}
    assert len(history) == len(got) == 4  # each step once, across both sessions
    assert got == {s: {c: pytest.approx(want[c][s], rel=1e-12) for c in want if s in want[c]} for s in got}
    configs = [r["run"]["config"]["update"] for r in records if r["type"] == "run"]
    assert len(configs) == 2 and all(c["config"] == saved["config"] and c["split"] == "all" for c in configs)
    assert [c["train"]["steps"] for c in configs] == [2, 4]


def test_a_config_files_unknown_logger_is_one_line_naming_the_file_and_the_accepted_ones(tmp_path):
    (tmp_path / "ws").mkdir()
    (tmp_path / "bad.yaml").write_text("log: [tensorboard, mlflow]\n")
    got = run_ghost("train", "hi", "--split", "all", "--config", "bad.yaml", "-w", "ws", cwd=tmp_path)
    err = got.stderr.strip().splitlines()
    assert got.returncode == 2 and len(err) == 1, got.stderr[-2000:]
    assert "--config bad.yaml: --log 'mlflow': no such logger; accepted: tensorboard, wandb-offline" in err[0], err[0]
    assert not (tmp_path / "ws" / "runs").exists()


def test_a_missing_library_names_the_pip_package(monkeypatch):
    import importlib.util

    from ghost_logs.errors import TrainingError
    from training.loggers import parse_log

    find = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "wandb" else find(name, *a))
    assert parse_log(["tensorboard,none", "tensorboard"]) == ("tensorboard",)
    with pytest.raises(TrainingError, match=r"--log wandb-offline needs the wandb package.*pip install wandb==0\.31\.0"):
        parse_log(["tensorboard,wandb-offline"])
