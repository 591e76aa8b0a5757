"""Training runs on disk: ``W/runs/<run-id>/`` with ``config.json``, ``metrics.parquet`` and
``checkpoints/step_<N>.pt`` (the names: :class:`ghost_logs.workspace.RunLayout`).

A checkpoint carries everything needed to use or continue it: the model state, the method and
its config, the normalisation statistics, the preprocessing config, the optimiser, scheduler and
RNG states, the step, and the split's name and manifest hash. :func:`load_policy` rebuilds the
model for inference from a checkpoint alone.

A checkpoint holds tensors and plain data only (dicts, lists, numbers, strings): it is read with
``torch.load(weights_only=True)``, which builds no object and runs no code, so a run folder from
someone else cannot run anything.

A run of a workspace on object storage (``-w s3://bucket/prefix``) is written in the workspace's
local cache folder, as its catalog is, and uploaded to ``<url>/runs/<run-id>/`` at each
checkpoint and when training finishes or pauses (:func:`publish_run`); :func:`resolve_run` fetches a run it does not have
locally from there, so ``ghost eval --run ID -w s3://...`` on another machine finds it. Anything else (a pickle of arbitrary objects, like checkpoints
written before this rule, whose statistics were numpy arrays) is refused in one line;
:func:`convert_run` (``ghost runs convert RUN --trust-pickle``) rewrites such a run's checkpoints
once, explicitly, for a user who trusts where they came from.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import re
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from ghost_logs import storage
from ghost_logs.atomic import atomic_write_text
from ghost_logs.errors import TrainingError
from ghost_logs.workspace import CHECKPOINTS_DIR, RUN_CONFIG_FILE, RUNS_DIR, RunLayout, Workspace
from training.preprocess import PreprocessConfig

RUN_FORMAT = "ghost.run/1"


def runs_dir(workspace: str | os.PathLike[str]) -> Path:
    return Workspace.of(workspace).runs_dir


def new_run_id(method: str, split: str) -> str:
    now = _dt.datetime.now(_dt.UTC).strftime("%Y%m%d-%H%M%S")
    return f"{method}-{split}-{now}-{uuid.uuid4().hex[:6]}"


def resolve_run(run: str | os.PathLike[str], workspace: str | os.PathLike[str] | None) -> Path:
    """A run folder from its id (under ``W/runs``) or its path."""
    p = Path(run)
    if RunLayout(p).config_path.is_file():
        return p
    if workspace is not None and (Workspace.of(workspace).run(str(run)).config_path.is_file()
                                  or fetch_run(str(run), workspace)):
        return Workspace.of(workspace).run(str(run)).root
    have = ", ".join(r["run_id"] for r in list_runs(workspace)) if workspace is not None else ""
    raise TrainingError(f"no training run {str(run)!r}" + (f" in {runs_dir(workspace)} (runs: {have or 'none'})" if workspace else "")
                        + "; runs are the folders of W/runs (and the catalog's runs table)")


_RUN_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")  # a folder name, never a path


def _remote_run(run_id: str, workspace: str | os.PathLike[str] | Workspace) -> str | None:
    """``<url>/runs/<run-id>`` of a workspace on object storage; None for a local one."""
    ws = Workspace.of(workspace)
    return str(storage.join(ws.remote, RUNS_DIR, run_id)) if ws.remote and _RUN_ID.match(run_id) else None


def publish_run(run_dir: Path, workspace: str | os.PathLike[str] | Workspace) -> int:
    """Upload a run of a workspace on object storage to ``<url>/runs/<run-id>/``: its files, except
    checkpoints already there at the same size (a checkpoint never changes once written), and
    ``config.json`` last, so a run found there is complete. Returns the files uploaded (0 locally)."""
    url = _remote_run(Path(run_dir).name, workspace)
    if url is None:
        return 0
    have = storage.list_files(url, "")
    files = sorted((q for q in Path(run_dir).rglob("*") if q.is_file() and not q.name.startswith(".")),
                   key=lambda q: (q.name == RUN_CONFIG_FILE, q.as_posix()))
    sent = 0
    for q in files:
        target = str(storage.join(url, q.relative_to(run_dir).as_posix()))
        if q.parent.name == CHECKPOINTS_DIR and target in have and have[target].size_bytes == q.stat().st_size:
            continue
        storage.publish(q, target)
        sent += 1
    return sent


def fetch_run(run_id: str, workspace: str | os.PathLike[str] | Workspace) -> bool:
    """Download run ``run_id`` of a workspace on object storage into its local cache folder, when
    the bucket has it (its ``config.json``); False otherwise (and for a local workspace)."""
    url = _remote_run(run_id, workspace)
    if url is None or storage.stat(str(storage.join(url, RUN_CONFIG_FILE))) is None:
        return False
    local = Workspace.of(workspace).run(run_id).root
    local.parent.mkdir(parents=True, exist_ok=True)
    return bool(storage.download_tree(url, local))


def read_run(run_dir: Path) -> dict[str, Any]:
    try:
        return json.loads(RunLayout(Path(run_dir)).config_path.read_text())
    except (OSError, ValueError) as exc:
        raise TrainingError(f"{RunLayout(Path(run_dir)).config_path} is not readable ({exc})") from None


def write_run(run_dir: Path, info: dict[str, Any]) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(RunLayout(Path(run_dir)).config_path, json.dumps(info, indent=1, sort_keys=True))


def record_evaluation(run_dir: Path, kind: str, key: str, result: dict[str, Any]) -> None:
    """Keep an offline evaluation's numbers in the run's ``config.json`` under
    ``evaluations.<kind>.<key>``: the catalog mirrors that file, so the dashboard's Runs page shows them."""
    info = read_run(run_dir)
    info.setdefault("evaluations", {}).setdefault(kind, {})[key] = result
    write_run(Path(run_dir), info)


def checkpoints(run_dir: Path) -> dict[int, Path]:
    return RunLayout(Path(run_dir)).checkpoints()


def plain(obj: Any) -> Any:
    """``obj`` as tensors and plain data: numpy arrays become tensors, numpy scalars numbers."""
    import numpy as np

    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(plain(v) for v in obj)
    return obj


def save_checkpoint(run_dir: Path, step: int, payload: dict[str, Any]) -> Path:
    """Write ``checkpoints/step_<step>.pt`` atomically (temp file, then rename), as tensors and
    plain data; a payload that would not load with ``weights_only=True`` is refused before writing."""
    path = RunLayout(Path(run_dir)).checkpoint_path(step)
    d = path.parent
    d.mkdir(parents=True, exist_ok=True)
    tmp = d / f".step_{step}.pt.tmp-{os.getpid()}"
    torch.save(plain(payload), tmp)
    try:
        torch.load(tmp, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - a bug here must not leave a checkpoint no one can load safely
        tmp.unlink(missing_ok=True)
        raise TrainingError(f"checkpoint step {step} of {run_dir} holds more than tensors and plain data ({exc})") from None
    os.replace(tmp, path)
    return path


def read_checkpoint(path: Path, map_location: str = "cpu") -> dict[str, Any]:
    """One checkpoint file, tensors and plain data only (no code runs); a one-line refusal otherwise."""
    import pickle

    try:
        ck = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError:
        run = Path(path).parent.parent
        raise TrainingError(f"{path} is not a plain-data checkpoint (loading it would run pickled code, which is never "
                            f"done); if you trust its source, convert it once: `ghost runs convert {run} --trust-pickle`"
                            ) from None
    except (OSError, RuntimeError, EOFError, ValueError) as exc:
        raise TrainingError(f"{path} is not a readable checkpoint ({type(exc).__name__}: {exc}); "
                            "train again or restore the file") from None
    if not isinstance(ck, dict) or "model" not in ck or "method" not in ck:
        raise TrainingError(f"{path} is not a GHOST checkpoint (no method and model state)")
    return ck


def load_checkpoint(run_dir: Path, step: int | None = None, map_location: str = "cpu") -> dict[str, Any]:
    cks = checkpoints(run_dir)
    if not cks:
        raise TrainingError(f"run {run_dir} has no checkpoint yet (checkpoints/step_<N>.pt)")
    if step is None:
        step = max(cks)
    if step not in cks:
        raise TrainingError(f"run {run_dir} has no checkpoint at step {step}; it has {sorted(cks)}")
    return read_checkpoint(cks[step], map_location)


def convert_run(run_dir: Path, trust_pickle: bool = False) -> list[Path]:
    """Rewrite a run's pickled checkpoints as tensors and plain data; returns the files rewritten.

    Reading a pickle runs whatever code it names, so this needs ``trust_pickle``: only for runs
    from a source the user trusts. Checkpoints that already load safely are left as they are."""
    import pickle

    if not trust_pickle:
        raise TrainingError("converting unpickles the checkpoints, which runs any code they contain: pass "
                            "--trust-pickle only for a run from a source you trust")
    done = []
    for step, path in checkpoints(run_dir).items():
        try:
            torch.load(path, map_location="cpu", weights_only=True)
            continue
        except pickle.UnpicklingError:
            pass
        payload = torch.load(path, map_location="cpu", weights_only=False)  # trusted by the caller
        save_checkpoint(Path(run_dir), step, payload)
        done.append(path)
    return done


@dataclass
class LoadedPolicy:
    """A model ready for inference (``eval()``), with what is needed to feed it."""

    model: torch.nn.Module
    preprocess: PreprocessConfig
    method: str
    config: Any
    run_id: str
    step: int
    split: str
    stats: dict[str, Any]


def apply_ema(model: torch.nn.Module, ema_state: dict[str, Any] | None, where: Path) -> None:
    """Copy the EMA weights (diffusers ``EMAModel.state_dict()``: ``shadow_params`` in the order of
    ``model.parameters()``) into ``model``; nothing when the run kept none."""
    shadow = (ema_state or {}).get("shadow_params")
    if not shadow:
        return
    params = list(model.parameters())
    if len(shadow) != len(params) or any(s.shape != p.shape for s, p in zip(shadow, params, strict=True)):
        raise TrainingError(f"{where}: the checkpoint's EMA weights do not match its model; "
                            "retrain, or load the raw weights with use_ema=false")
    with torch.no_grad():
        for p, s in zip(params, shadow, strict=True):
            p.copy_(s)


def build_model(method_name: str, config_dict: dict[str, Any], stats: dict[str, Any]) -> tuple[torch.nn.Module, Any]:
    from training.registry import get_method

    method = get_method(method_name)
    cfg = method.config_from_dict(config_dict)
    return method.model(cfg, stats), cfg  # type: ignore[misc]


def load_policy(run_dir_or_id: str | os.PathLike[str], workspace: str | os.PathLike[str] | None = None,
                step: int | None = None, device: str = "cpu") -> LoadedPolicy:
    """The run's model at ``step`` (default: its latest checkpoint), in eval mode on ``device``; with
    the EMA of its weights where the run kept one (``use_ema``), as Diffusion Policy evaluates."""
    run_dir = resolve_run(run_dir_or_id, workspace)
    ck = load_checkpoint(run_dir, step)
    model, cfg = build_model(ck["method"], ck["config"], ck.get("stats") or {})
    model.load_state_dict(ck["model"])
    apply_ema(model, ck.get("ema"), run_dir)
    model.to(device).eval()
    return LoadedPolicy(model, PreprocessConfig.from_dict(ck["preprocess"]), ck["method"], cfg, ck["run_id"],
                        int(ck["step"]), ck["split"]["name"], ck.get("stats") or {})


def list_runs(workspace: str | os.PathLike[str] | None) -> list[dict[str, Any]]:
    """One dict per run folder (its config.json plus the latest checkpoint), oldest first."""
    out = []
    d = runs_dir(workspace) if workspace is not None else None
    for p in sorted(d.iterdir()) if d is not None and d.is_dir() else []:
        if RunLayout(p).config_path.is_file():
            try:
                info = read_run(p)
            except TrainingError:
                continue
            cks = checkpoints(p)
            info["path"] = str(p)
            info["latest_step"] = max(cks) if cks else None
            out.append(info)
    return sorted(out, key=lambda r: (r.get("created_at", ""), r.get("run_id", "")))


def runs_table(workspace: str | os.PathLike[str]) -> Any:
    """``ghost runs``: one row per run, oldest first — id, method, split, steps done / planned,
    status, the last logged loss and validation errors (None where the method logs none), folder."""
    import polars as pl

    rows = []
    for r in list_runs(workspace):
        final = r.get("final") or {}
        val_err = final.get("val_grasp_err_m", final.get("val_action_pos_err_m"))
        rows.append({"run": r.get("run_id"), "method": r.get("method"), "split": r.get("split"),
                     "step": r.get("last_step", r.get("latest_step")), "steps": r.get("steps"),
                     "status": r.get("status"), "loss": final.get("loss"), "val_loss": final.get("val_loss"),
                     "val_err_cm": None if val_err is None else 100 * float(val_err), "path": r["path"]})
    schema = {"run": pl.Utf8, "method": pl.Utf8, "split": pl.Utf8, "step": pl.Int64, "steps": pl.Int64,
              "status": pl.Utf8, "loss": pl.Float64, "val_loss": pl.Float64, "val_err_cm": pl.Float64, "path": pl.Utf8}
    return pl.DataFrame(rows, schema=schema)
