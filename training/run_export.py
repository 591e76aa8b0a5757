"""A run folder to hand out: the weights evaluation uses (the EMA where the run kept one), optionally
as float16, with the run's config and normalisation statistics — no optimiser, scheduler, EMA copy
or RNG state, so a π_lo of 72 MB becomes ~9 MB. Loads like any run (``ghost eval --lo FOLDER``);
it cannot be resumed. ``SHA256SUMS`` beside it lists every file's hash (``sha256sum -c``). ``out`` may be
an ``s3://`` prefix."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import torch

from ghost_logs import storage
from ghost_logs.catalog.rows import sha256_file
from ghost_logs.errors import TrainingError
from ghost_logs.storage import StorageError
from training.runs import RunLayout, apply_ema, build_model, load_checkpoint, resolve_run, save_checkpoint

DTYPES = {"float32": torch.float32, "float16": torch.float16}


def export_run(run: str | os.PathLike[str], out: str | os.PathLike[str], *, workspace: str | os.PathLike[str] | None = None,
               dtype: str = "float16", overwrite: bool = False) -> Path | str:
    """Write the slim copy of ``run``'s latest checkpoint to the folder ``out`` (a path, or an
    ``s3://…`` URL: built locally, then uploaded with ``SHA256SUMS`` last); returns ``out``."""
    if dtype not in DTYPES:
        raise TrainingError(f"dtype {dtype!r}: use one of {sorted(DTYPES)}")
    src = resolve_run(run, workspace)
    remote = storage.is_url(out)
    if remote:
        taken = storage.list_files(str(out).rstrip("/"), "")
        if taken and not overwrite:
            raise TrainingError(f"{out} holds {len(taken)} object(s); choose another prefix or pass --overwrite")
        parent = Path(tempfile.mkdtemp(prefix="ghost-run-export-"))
    else:
        taken, parent = {}, Path(out).parent
        if Path(out).exists() and not overwrite:
            raise TrainingError(f"{out} exists; choose another folder or pass --overwrite")
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{storage.name_of(storage.location(out))}.tmp-", dir=parent))
    tmp.chmod(0o755)  # mkdtemp makes it private; an export is for others to read
    keep = False
    try:  # built aside, then renamed (or uploaded): no half-written export under the final name
        _write_slim(src, tmp, dtype)
        if not remote:
            dst = Path(out)
            if dst.exists():
                shutil.rmtree(dst)
            os.replace(tmp, dst)
            return dst
        try:
            _upload(tmp, str(out).rstrip("/"), stale=set(taken))
        except StorageError as exc:  # kept, so the error's "local copy is kept at" holds
            keep = True
            raise TrainingError(f"{exc}; the whole export is kept at {tmp} (delete it when done); "
                                "run the export again with --overwrite to replace what went up") from None
        return str(out).rstrip("/")
    finally:
        if not keep:
            shutil.rmtree(tmp, ignore_errors=True)
            if remote:
                shutil.rmtree(parent, ignore_errors=True)


def _write_slim(src: Path, tmp: Path, dtype: str) -> None:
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
    (tmp / RunLayout(tmp).config_path.name).write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")
    save_checkpoint(tmp, int(ck["step"]), {**keep, "model": weights, "optimizer": None, "scheduler": None,
                                           "ema": None, "rng": None})
    sums = [f"{sha256_file(p)}  {p.relative_to(tmp).as_posix()}" for p in sorted(tmp.rglob("*")) if p.is_file()]
    (tmp / "SHA256SUMS").write_text("\n".join(sums) + "\n")


def _upload(local: Path, url: str, stale: set[str]) -> None:
    """Every file, each whole (``storage.publish``), ``SHA256SUMS`` last: a reader that waits for it
    sees a complete export. Objects of an overwritten export that this one lacks are deleted first."""
    files = sorted((p for p in local.rglob("*") if p.is_file()), key=lambda p: p.name == "SHA256SUMS")
    targets = [str(storage.join(url, p.relative_to(local).as_posix())) for p in files]
    for old in sorted(stale - set(targets)) + ([f"{url}/SHA256SUMS"] if f"{url}/SHA256SUMS" in stale else []):
        storage.delete(old)
    for p, target in zip(files, targets, strict=True):
        storage.publish(p, target)
