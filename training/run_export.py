"""A run folder to hand out: the weights evaluation uses (the EMA where the run kept one), optionally
as float16, with the run's config and normalisation statistics — no optimiser, scheduler, EMA copy
or RNG state, so a π_lo of 72 MB becomes ~9 MB. Loads like any run (``ghost eval --lo FOLDER``);
it cannot be resumed. ``SHA256SUMS`` beside it lists every file's hash (``sha256sum -c``)."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import torch

from ghost_logs.catalog.rows import sha256_file
from ghost_logs.errors import TrainingError
from training.runs import RunLayout, apply_ema, build_model, load_checkpoint, resolve_run, save_checkpoint

DTYPES = {"float32": torch.float32, "float16": torch.float16}


def export_run(run: str | os.PathLike[str], out: str | os.PathLike[str], *, workspace: str | os.PathLike[str] | None = None,
               dtype: str = "float16", overwrite: bool = False) -> Path:
    """Write the slim copy of ``run``'s latest checkpoint to the folder ``out``; returns it."""
    if dtype not in DTYPES:
        raise TrainingError(f"dtype {dtype!r}: use one of {sorted(DTYPES)}")
    src = resolve_run(run, workspace)
    dst = Path(out)
    if dst.exists() and not overwrite:
        raise TrainingError(f"{dst} exists; choose another folder or pass --overwrite")
    ck = load_checkpoint(src)
    model, _ = build_model(ck["method"], ck["config"], ck.get("stats") or {})
    model.load_state_dict(ck["model"])
    apply_ema(model, ck.get("ema"), src)
    weights = {k: (v.to(DTYPES[dtype]) if v.is_floating_point() else v) for k, v in model.state_dict().items()}
    keep = {k: ck[k] for k in ("format", "method", "run_id", "step", "config", "train", "stats", "preprocess", "split")
            if k in ck}
    info = json.loads(RunLayout(src).config_path.read_text())
    info.update(status="finished", exported={"from_step": int(ck["step"]), "dtype": dtype,
                                             "weights": "ema" if (ck.get("ema") or {}).get("shadow_params") else "raw"})
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dst.name}.tmp-", dir=dst.parent))
    tmp.chmod(0o755)  # mkdtemp makes it private; an export is for others to read
    try:  # built aside, then renamed: no half-written export under the final name
        (tmp / RunLayout(tmp).config_path.name).write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")
        save_checkpoint(tmp, int(ck["step"]), {**keep, "model": weights, "optimizer": None, "scheduler": None,
                                               "ema": None, "rng": None})
        sums = [f"{sha256_file(p)}  {p.relative_to(tmp).as_posix()}" for p in sorted(tmp.rglob("*")) if p.is_file()]
        (tmp / "SHA256SUMS").write_text("\n".join(sums) + "\n")
        if dst.exists():
            shutil.rmtree(dst)
        os.replace(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dst

