"""The training loop of every method: one function, :func:`train`, the same under ``torchrun``.

Batches: torch's ``DistributedSampler`` (one replica without torchrun) over the training samples,
cut into batches per epoch; every sample's augmentation seed is a function of (seed, epoch,
sample), so a resumed run sees exactly the batches it would have seen, and N ranks with batch b
see the same samples as one process with batch N*b. Distribution is torch's DDP (gloo on CPU,
nccl on GPU); nothing home-made.
"""

from __future__ import annotations

import datetime as _dt
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from ghost_logs import storage
from ghost_logs.errors import TrainingError
from ghost_logs.workspace import RunLayout
from training import runs as R
from training.configbase import merge_fields
from training.data import collate, require_cameras, split_episodes
from training.frame_cache import CacheShard
from training.loggers import MetricLogger, open_loggers
from training.metrics import validation_metrics
from training.optim import make_ema, make_lr_scheduler, make_optimizer
from training.registry import DataRequest, Method, get_method
from training.train_config import TrainConfig, TrainOptions, fresh_settings, split_init_from


# ----------------------------------------------------------------------------- distribution
def dist_info() -> tuple[int, int]:
    """(rank, world size) from torchrun's environment (0, 1 without it)."""
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def _init_dist(device: str) -> tuple[int, int]:
    rank, world = dist_info()
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    return rank, world


def _mean_over_ranks(x: float, world: int) -> float:
    if world == 1:
        return x
    t = torch.tensor([x], dtype=torch.float64)
    dist.all_reduce(t)
    return float(t.item()) / world


def aug_seed(seed: int, epoch: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, epoch, index]).generate_state(1)[0])


def epoch_batches(dataset: torch.utils.data.Dataset, batch: int, seed: int, epoch: int, world: int, rank: int,
                  augment: bool = True) -> list[list[tuple[int, int | None]]]:
    sampler = torch.utils.data.DistributedSampler(dataset, num_replicas=world, rank=rank, shuffle=True, seed=seed,
                                                  drop_last=True)
    sampler.set_epoch(epoch)
    idx = list(sampler)
    return [[(i, aug_seed(seed, epoch, i) if augment else None) for i in idx[b * batch : (b + 1) * batch]]
            for b in range(len(idx) // batch)]


# ----------------------------------------------------------------------------- data and model
def make_datasets(method: Method, cfg: Any, tcfg: TrainConfig, workspace: Path | str, episodes: list, progress: bool
                  ) -> tuple[torch.utils.data.Dataset, torch.utils.data.Dataset | None]:
    """The run's datasets; under torchrun every rank calls this together (the ranks of a machine
    share the frame-cache decoding, ``training.frame_cache.CacheShard``)."""
    shard = CacheShard.from_env()
    req = DataRequest(episodes, workspace, tcfg.val_stride, progress and shard.rank == 0, (shard.rank, shard.world))
    train, val = method.datasets(cfg, req)  # type: ignore[misc]
    if len(train) == 0:
        raise TrainingError("the split's training part has no samples (no episode with a sub-goal after its first step)")
    return train, val


def _to(batch: dict[str, torch.Tensor], device: str) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def validate(model: torch.nn.Module, val: torch.utils.data.Dataset, tcfg: TrainConfig, batch: int,
             device: str) -> dict[str, float]:
    """Validation metrics on a fixed, evenly spaced subset of the val samples (training.metrics)."""
    return validation_metrics(model, val, tcfg.val_max_samples, batch, tcfg.seed, tcfg.action_eval_batches, device)


# ----------------------------------------------------------------------------- the run's state
@dataclass
class TrainState:
    """Everything a run carries from step to step: what it trains, how, and where it stands."""

    method: Method
    cfg: Any
    tcfg: TrainConfig
    run_dir: Path
    info: dict[str, Any]                     # the run's config.json
    model: torch.nn.Module
    opt: torch.optim.Optimizer
    sched: Any
    ema: Any
    train_ds: torch.utils.data.Dataset
    val_ds: torch.utils.data.Dataset | None
    stats: dict[str, Any]
    mhash: str                               # the split manifest's sha256
    device: str = "cpu"
    rank: int = 0
    world: int = 1
    step: int = 0
    rows: list[dict[str, Any]] = field(default_factory=list)  # logged metrics so far
    ddp: torch.nn.Module | None = None       # the model as the loop calls it (DDP-wrapped under torchrun)
    logger: MetricLogger | None = None       # rank 0's ``--log`` loggers: each metrics row goes to them too
    workspace: Path | str = ""               # where the run belongs (a URL: the run is uploaded at each checkpoint)


@dataclass
class _Setup:
    """A run's settings before any data is read: new (from a preset) or resumed (from its folder)."""

    cfg: Any
    tcfg: TrainConfig
    split: str
    run_dir: Path | None = None
    info: dict[str, Any] = field(default_factory=dict)
    init: _WarmStart | None = None   # a new run's starting weights (``--init-from``)


@dataclass(frozen=True)
class _WarmStart:
    """The weights a new run starts from: another run's checkpoint, with its EMA applied where it
    kept one (the weights its evaluation used), and the normalisation statistics they were
    trained with — kept, so a weight means what it meant (a new split's min-max would shift it)."""

    run_id: str
    step: int
    path: str
    config: dict[str, Any]
    stats: dict[str, Any]
    weights: dict[str, Any]

    def record(self) -> dict[str, Any]:
        return {"run_id": self.run_id, "step": self.step, "path": self.path}


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


# ----------------------------------------------------------------------------- the loop
class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`train`: the run was checkpointed at ``step`` and marked ``paused``."""

    def __init__(self, run_dir: Path, step: int) -> None:
        super().__init__(f"interrupted at step {step}; checkpoint saved in {run_dir}")
        self.run_dir, self.step = run_dir, step

    def __reduce__(self) -> tuple[type, tuple[Path, int]]:  # crosses process pools (the experiment's workers)
        return type(self), (self.run_dir, self.step)


def train(method_name: str, split: str, workspace: str | os.PathLike[str], **options: Any) -> Path:
    """Train (or resume) a run; returns its folder. ``options``: the fields of :class:`TrainOptions`;
    ``until`` stops early at that step, which is how a run is trained in pieces. ``workspace`` may be
    the URL of one on object storage: its episodes are read from there, the frame cache and the
    run folder are local (its cache folder, ``ghost_logs.storage.cache_dir``)."""
    ours = not (dist.is_available() and dist.is_initialized())  # a caller's own group is the caller's to end
    try:
        return _train(method_name, split, workspace, options)
    finally:
        if ours:
            _end_dist()


def _end_dist() -> None:
    """Tear down the process group this run made, before the interpreter exits: a gloo group left
    to the interpreter's shutdown can abort the process ("terminate called without an active
    exception") while its peer is still connected, and torchrun then reports the run as failed."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def _train(method_name: str, split: str, workspace: str | os.PathLike[str], options: dict[str, Any]) -> Path:
    o = TrainOptions.from_dict(options, "train()")
    preset, steps, resume, device, progress = o.preset, o.steps, o.resume, o.device, o.progress
    ws = storage.location(workspace)
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise TrainingError("--device cuda: no CUDA device is available here; use --device cpu")
    method = get_method(method_name)
    if not method.trainable:
        raise TrainingError(f"method {method_name!r} is not trained; it is evaluated from its runs (`ghost eval`)")
    setup = (_resumed(method, ws, resume, steps, split) if resume else
             _fresh(method, preset, split, steps, o.overrides, o.train_overrides, o.init_from, ws))
    st = _build(method, setup, ws, device, progress)
    if not resume:
        _start(st, ws, setup.split, preset, o.log)
        if setup.init is not None:
            st.info["init_from"] = setup.init.record()
    st.info.update(status="running", updated_at=_now(), steps=st.tcfg.steps, train=st.tcfg.to_dict())
    if st.rank == 0:
        R.write_run(st.run_dir, st.info)
    st.ddp = torch.nn.parallel.DistributedDataParallel(st.model) if st.world > 1 else st.model
    stop = min(st.tcfg.steps, o.until or st.tcfg.steps)
    sigint = _DeferredInterrupt(st.world == 1)
    try:
        if st.rank == 0:
            st.logger = _open_loggers(st)
        with sigint:
            _loop(st, stop, progress, sigint)
    except BaseException as exc:
        # our own stop sits on a step boundary; so does a loader whose worker processes the Ctrl-C killed
        at_boundary = isinstance(exc, _StopAtStep) or not isinstance(exc, KeyboardInterrupt | TrainingError)
        if st.rank == 0 and sigint.hit and at_boundary:
            _pause(st)  # every finished step is kept: the next --resume continues from here
            R.publish_run(st.run_dir, st.workspace)
            raise TrainingInterrupted(st.run_dir, st.step) from None
        if st.rank == 0:
            R.write_run(st.run_dir, {**st.info, "status": "failed" if st.step < stop else st.info["status"]})
        raise
    finally:
        if st.logger is not None:
            st.logger.close()
    if st.rank == 0:
        final = {k: v for k, v in (st.rows[-1] if st.rows else {}).items() if v is not None}
        R.write_run(st.run_dir, {**st.info, "status": "finished" if st.step >= st.tcfg.steps else "paused",
                                 "last_step": st.step, "updated_at": _now(), "final": final})
        R.publish_run(st.run_dir, st.workspace)  # ... and its final config.json
    if st.world > 1:
        dist.barrier()  # no rank returns before the run's files are final
    return st.run_dir


def _pause(st: TrainState) -> None:
    """The interrupted run's checkpoint at its last finished step, and status ``paused``."""
    if st.step > 0 and st.step not in R.checkpoints(st.run_dir):
        _save(st)
    final = {k: v for k, v in (st.rows[-1] if st.rows else {}).items() if v is not None}
    R.write_run(st.run_dir, {**st.info, "status": "paused" if st.step > 0 else "failed", "last_step": st.step,
                             "updated_at": _now(), "final": final})


class _StopAtStep(KeyboardInterrupt):
    """The loop's stop after the step during which Ctrl-C came."""


class _DeferredInterrupt:
    """Ctrl-C (SIGINT) inside the loop sets ``hit`` instead of raising mid-step, so the step in
    progress finishes and the state saved is a step boundary; the loop stops after that step. A
    second Ctrl-C raises at once. Off under torchrun (``enabled`` False): ranks must stop together."""

    def __init__(self, enabled: bool) -> None:
        self.enabled, self.hit, self._old = enabled, False, None

    def __enter__(self) -> _DeferredInterrupt:
        import signal
        import threading

        if self.enabled and threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._on_sigint)
        return self

    def _on_sigint(self, signum: int, frame: Any) -> None:
        import signal

        self.hit = True
        signal.signal(signal.SIGINT, self._old)  # the second Ctrl-C is not deferred

    def __exit__(self, *exc: object) -> None:
        import signal

        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def _resumed(method: Method, ws: Path | str, resume: str, steps: int | None, split: str | None) -> _Setup:
    run_dir = R.resolve_run(resume, ws)
    info = R.read_run(run_dir)
    if info["method"] != method.name:
        raise TrainingError(f"run {info['run_id']} is a {info['method']!r} run, not {method.name!r}")
    if split and split != info["split"]:
        raise TrainingError(f"--split {split!r}: run {info['run_id']} trains on split {info['split']!r} and keeps it; "
                            "leave --split out to resume, or start a new run on that split")
    cfg = method.config_from_dict(info["config"])
    tcfg = TrainConfig.from_dict({**info["train"], **({"steps": steps} if steps is not None else {})}, "run train config")
    return _Setup(cfg, tcfg, info["split"], run_dir, info)


def _fresh(method: Method, preset: str, split: str, steps: int | None, overrides: dict[str, Any] | None,
           train_overrides: dict[str, Any] | None, init_from: str | None = None, ws: Path | str | None = None
           ) -> _Setup:
    if init_from is None:
        cfg, tcfg = fresh_settings(method, preset, steps, overrides, train_overrides)
        return _Setup(cfg, tcfg, split)
    init = _warm_start(method, init_from, ws)
    _, tcfg = fresh_settings(method, preset, steps, None, train_overrides)
    # the model config is the starting run's (its architecture is what the weights fit), --set over it
    cfg = method.config_cls.from_dict(merge_fields(init.config, overrides or {}),  # type: ignore[union-attr]
                                      f"--set over run {init.run_id}'s config")
    changed = [k for k, v in cfg.to_dict().items() if k.endswith("_run") and v != init.config.get(k)]
    if method.prepare is not None and changed:  # prepare() is skipped: the weights it loads come with the start
        raise TrainingError(f"--init-from {init.run_id}: --set {changed[0]} would name another run than the one "
                            f"whose weights the start already holds ({init.config.get(changed[0])!r}); leave it out")
    return _Setup(cfg, tcfg, split, init=init)


def _warm_start(method: Method, spec: str, ws: Path | str | None) -> _WarmStart:
    """``--init-from RUN[@STEP]``: that run's weights (EMA applied), config and statistics."""
    run, step = split_init_from(spec)
    run_dir = R.resolve_run(run, ws)
    pol = R.load_policy(run_dir, None, step)
    if pol.method != method.name:
        raise TrainingError(f"--init-from {spec}: run {pol.run_id} is a {pol.method!r} run; a {method.name!r} run "
                            f"starts from {method.name!r} weights only")
    return _WarmStart(pol.run_id, pol.step, str(run_dir.resolve()), pol.config.to_dict(), pol.stats,
                      pol.model.state_dict())


def _load_warm_start(model: torch.nn.Module, init: _WarmStart) -> None:
    try:
        model.load_state_dict(init.weights, strict=True)
    except RuntimeError as exc:
        first = " ".join(str(exc).split())[:300]
        raise TrainingError(f"--init-from {init.run_id}@{init.step}: its weights do not fit this run's model ({first}); "
                            "leave out the --set that changes the architecture") from None


def _build(method: Method, setup: _Setup, ws: Path | str, device: str, progress: bool) -> TrainState:
    """Datasets, model, optimiser, schedule and EMA (and, resuming, their states from the checkpoint)."""
    cfg, tcfg, split = setup.cfg, setup.tcfg, setup.split
    model_probe = method.model(cfg, None)  # type: ignore[misc]  # a missing backbone folder fails here, before any data work
    del model_probe
    rank, world = _init_dist(device)
    split_obj, episodes = split_episodes(ws, split)
    read = [e for e in episodes if e.is_robot] if method.robot_only(cfg) else episodes  # what its datasets open
    require_cameras(split, read, tuple(method.preprocess(cfg).cameras), lambda cams: _cameras_set(cfg, cams))  # type: ignore[misc]
    mhash = split_obj.manifest_sha256
    if setup.run_dir is not None and setup.info["split_manifest_sha256"] != mhash:
        raise TrainingError(f"split {split!r} changed since run {setup.info['run_id']} started (manifest hash differs); "
                            "start a new run")
    train_ds, val_ds = make_datasets(method, cfg, tcfg, ws, episodes, progress)
    # resumed: the checkpoint's own statistics (a warm-started run's are its start's, not its split's)
    ck = R.load_checkpoint(setup.run_dir, None, map_location=device) if setup.run_dir is not None else None
    if setup.init is not None:
        stats = setup.init.stats
    elif ck is not None:
        stats = ck.get("stats") or {}
    else:
        stats = train_ds.stats() if hasattr(train_ds, "stats") else {}
    torch.manual_seed(tcfg.seed)
    model = method.model(cfg, stats).to(device)  # type: ignore[misc]
    if setup.init is not None:
        _load_warm_start(model, setup.init)  # instead of prepare(): the starting run's weights hold all of it
    elif method.prepare is not None and setup.run_dir is None:
        method.prepare(model, cfg, ws)
    opt = make_optimizer(cfg, model)
    st = TrainState(method, cfg, tcfg, setup.run_dir or Path(), setup.info, model, opt,
                    make_lr_scheduler(cfg, opt, tcfg.steps), make_ema(cfg, model), train_ds, val_ds, stats, mhash,
                    device, rank, world, workspace=ws)
    if ck is not None:
        _restore(st, ck)
    return st


def _cameras_set(cfg: Any, cams: list[str]) -> str:
    """The ``--set`` that makes ``cfg`` read only ``cams`` (a top-level ``cameras`` field, or its ``pre``'s)."""
    import json

    if hasattr(cfg, "cameras"):
        return f"--set cameras='{json.dumps(cams)}'"
    pre = getattr(cfg, "pre", None)
    depth = [c for c in getattr(pre, "depth_cameras", ()) if c in cams] or cams[:1]
    return f"--set pre='{json.dumps({'cameras': cams, 'depth_cameras': depth})}'"


def _restore(st: TrainState, ck: dict[str, Any]) -> None:
    """A resumed run's model, optimiser, schedule, EMA and RNG states, step and metrics so far,
    from its latest checkpoint ``ck``."""
    st.model.load_state_dict(ck["model"])
    st.opt.load_state_dict(ck["optimizer"])
    st.sched.load_state_dict(ck["scheduler"])
    if st.ema is not None and ck.get("ema"):
        st.ema.load_state_dict(ck["ema"])
    torch.set_rng_state(ck["rng"]["torch"])
    st.step = int(ck["step"])
    st.rows = _read_metrics(st.run_dir, st.step)


def _open_loggers(st: TrainState) -> MetricLogger:
    """The run's ``log`` loggers; their config is what config.json holds of the run's settings."""
    keep = ("run_id", "method", "split", "split_manifest_sha256", "preset", "config", "train", "preprocess", "log")
    return open_loggers(st.info.get("log", ()), st.run_dir, {k: st.info[k] for k in keep if k in st.info},
                        resume_step=st.step)


def _start(st: TrainState, ws: Path | str, split: str, preset: str, log: tuple[str, ...] = ()) -> None:
    """A new run's id (agreed by every rank), folder and config.json contents."""
    run_id = R.new_run_id(st.method.name, split)
    if st.world > 1:  # every rank must agree on the run id
        obj = [run_id]
        dist.broadcast_object_list(obj, 0)
        run_id = obj[0]
    st.run_dir = R.runs_dir(ws) / run_id
    st.info = {"format": R.RUN_FORMAT, "run_id": run_id, "method": st.method.name, "split": split,
               "split_manifest_sha256": st.mhash, "preset": preset, "config": st.cfg.to_dict(),
               "train": st.tcfg.to_dict(), "preprocess": st.method.preprocess(st.cfg).to_dict(),  # type: ignore[misc]
               "created_at": _now(), "device": st.device, "world_size": st.world,
               "num_train_samples": len(st.train_ds),
               "num_val_samples": len(st.val_ds) if st.val_ds is not None else 0, "log": list(log)}


def _loop(st: TrainState, stop: int, progress: bool, sigint: _DeferredInterrupt) -> None:
    from tqdm import tqdm

    batch, tcfg = st.cfg.batch_size, st.tcfg
    per_epoch = len(epoch_batches(st.train_ds, batch, tcfg.seed, 0, st.world, st.rank))
    if per_epoch == 0:
        raise TrainingError(f"batch size {batch} x {st.world} rank(s) is larger than the {len(st.train_ds)} training samples")
    bar = tqdm(total=stop, initial=st.step, desc=f"train {st.method.name}", disable=not progress or st.rank != 0,
               dynamic_ncols=True)
    st.model.train()
    window = _Window()
    while st.step < stop:
        epoch, offset = divmod(st.step, per_epoch)
        batches = epoch_batches(st.train_ds, batch, tcfg.seed, epoch, st.world, st.rank)[offset:]
        loader = torch.utils.data.DataLoader(st.train_ds, batch_sampler=batches, collate_fn=collate,
                                             num_workers=tcfg.num_workers,
                                             generator=torch.Generator().manual_seed(tcfg.seed + epoch))
        for b in loader:
            out = _step(st, b)
            window.add(float(out["loss"].detach()))
            if st.step % tcfg.log_every == 0 or st.step == stop:
                _log(st, out, window, stop, bar)
            bar.update(1)
            if st.rank == 0 and (st.step % tcfg.save_every == 0 or st.step == stop):
                _save(st)
                R.publish_run(st.run_dir, st.workspace)  # a workspace on object storage: each checkpoint
            if st.step >= stop or sigint.hit:
                break
        if sigint.hit and st.step < stop:
            bar.close()  # the interrupt's message starts on a line of its own
            raise _StopAtStep
    bar.close()


@dataclass
class _Window:
    """The steps since the last logged row: their count, summed loss and start time."""

    t0: float = field(default_factory=time.perf_counter)
    n: int = 0
    loss_sum: float = 0.0

    def add(self, loss: float) -> None:
        self.n += 1
        self.loss_sum += loss


def _step(st: TrainState, b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """One optimiser step on batch ``b``; returns the model's loss terms."""
    out = st.ddp(_to(b, st.device))  # type: ignore[misc]
    st.opt.zero_grad(set_to_none=True)
    out["loss"].backward()
    if st.tcfg.grad_clip:
        torch.nn.utils.clip_grad_norm_(st.model.parameters(), st.tcfg.grad_clip)
    st.opt.step()
    st.sched.step()
    if st.ema is not None:
        st.ema.step(st.model.parameters())
    st.step += 1
    return out


def _log(st: TrainState, out: dict[str, torch.Tensor], w: _Window, stop: int, bar: Any) -> None:
    """A metrics row for the window (validation at eval steps), written to metrics.parquet; resets the window."""
    batch, world = st.cfg.batch_size, st.world
    dt = time.perf_counter() - w.t0
    row = {"step": st.step, "loss": _mean_over_ranks(w.loss_sum / w.n, world), "lr": st.sched.get_last_lr()[0],
           "samples_per_s": w.n * batch * world / max(dt, 1e-9)}
    for k, v in out.items():
        if k != "loss":
            row[f"train_{k}"] = _mean_over_ranks(float(v), world)
    if (st.step % st.tcfg.eval_every == 0 or st.step == stop) and st.val_ds is not None and st.rank == 0:
        row.update(_validate_with_ema(st, batch))
    st.rows.append(row)
    bar.set_postfix(loss=f"{row['loss']:.4f}", **({"val_grasp_cm": f"{100 * row['val_grasp_err_m']:.1f}"}
                                               if "val_grasp_err_m" in row else {}))
    if st.rank == 0:
        _write_metrics(st.run_dir, st.rows)
        if st.logger is not None:
            st.logger.log_scalars(st.step, row)
    w.t0, w.n, w.loss_sum = time.perf_counter(), 0, 0.0


def _validate_with_ema(st: TrainState, batch: int) -> dict[str, float]:
    """Held-out metrics of the weights evaluation will use: the EMA where the run keeps one."""
    if st.ema is None:
        return validate(st.model, st.val_ds, st.tcfg, batch, st.device)
    params = list(st.model.parameters())
    st.ema.store(params)
    st.ema.copy_to(params)
    try:
        return validate(st.model, st.val_ds, st.tcfg, batch, st.device)
    finally:
        st.ema.restore(params)


def _save(st: TrainState) -> None:
    R.save_checkpoint(st.run_dir, st.step, {
        "format": R.RUN_FORMAT, "method": st.method.name, "run_id": st.info["run_id"], "step": st.step,
        "config": st.cfg.to_dict(), "train": st.tcfg.to_dict(), "stats": st.stats,
        "preprocess": st.method.preprocess(st.cfg).to_dict(),  # type: ignore[misc]
        "split": {"name": st.info["split"], "manifest_sha256": st.mhash}, "model": st.model.state_dict(),
        "optimizer": st.opt.state_dict(), "scheduler": st.sched.state_dict(),
        "ema": st.ema.state_dict() if st.ema else None, "rng": {"torch": torch.get_rng_state()}, "world_size": st.world,
    })


def _write_metrics(run_dir: Path, rows: list[dict[str, Any]]) -> None:
    import polars as pl

    final = RunLayout(run_dir).metrics_path
    tmp = final.with_name(f".{final.name}.tmp-{os.getpid()}")
    pl.DataFrame(rows, infer_schema_length=None).write_parquet(tmp)
    os.replace(tmp, final)


def _read_metrics(run_dir: Path, upto: int) -> list[dict[str, Any]]:
    import polars as pl

    p = RunLayout(run_dir).metrics_path
    if not p.is_file():
        return []
    return pl.read_parquet(p).filter(pl.col("step") <= upto).to_dicts()
