"""The settings of a training run, apart from the model's config: :class:`TrainConfig` (length,
evaluation, checkpoints, seeds, loader) and :class:`TrainOptions` (the keyword arguments of
:func:`training.trainer.train`). Kept free of torch, so ``ghost train`` checks every argument
in a fraction of a second, before the trainer (and torch) is imported."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ghost_logs.errors import TrainingError
from training.configbase import ConfigBase, merge_fields
from training.loggers import check_loggers, parse_log
from training.registry import Method


@dataclass(frozen=True)
class TrainConfig(ConfigBase):
    """The run, as opposed to the model: length, evaluation, checkpoints, seeds, loader."""

    steps: int = 2000
    eval_every: int = 500
    save_every: int = 1000
    log_every: int = 10
    seed: int = 0
    num_workers: int = 0
    grad_clip: float = 1.0
    val_stride: int = 5             # every n-th step of the val episodes
    val_max_samples: int = 256
    action_eval_batches: int = 2    # π_lo / DP: DDIM action error on this many val batches

    def __post_init__(self) -> None:
        for name in ("steps", "eval_every", "save_every", "log_every", "val_stride", "val_max_samples"):
            if getattr(self, name) <= 0:
                raise TrainingError(f"train config {name} must be > 0, got {getattr(self, name)}")
        if self.num_workers < 0 or self.grad_clip < 0:
            raise TrainingError("train config num_workers and grad_clip must be >= 0")

    @classmethod
    def preset(cls, cpu_steps: int, preset: str) -> TrainConfig:
        """The run settings of a preset; ``cpu_steps``: the method's run length on a CPU."""
        if preset == "paper":
            return cls(steps=100_000, eval_every=2000, save_every=5000, log_every=50, num_workers=8,
                       val_max_samples=2048)
        return cls(steps=cpu_steps)


@dataclass(frozen=True)
class TrainOptions(ConfigBase):
    """The options of :func:`train` (its keyword arguments)."""

    preset: str = "cpu"
    steps: int | None = None                          # total optimiser steps (default: the preset's)
    resume: str | None = None                         # continue this run (id or folder)
    device: str = "cpu"
    overrides: dict[str, Any] | None = None           # model-config fields (``--set``)
    train_overrides: dict[str, Any] | None = None     # TrainConfig fields (``--train-set``)
    until: int | None = None                          # stop early at this step (the schedule still spans ``steps``)
    progress: bool = True
    log: tuple[str, ...] = ()                         # also log metrics to these (training.loggers; ``--log``)
    init_from: str | None = None                      # warm start: this run's weights (``RUN`` or ``RUN@STEP``)

    def __post_init__(self) -> None:
        for name in ("steps", "until"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise TrainingError(f"--{name} must be >= 1 (total optimiser steps), got {v}")
        check_loggers(self.log)
        if self.log and self.resume:
            raise TrainingError("log does not apply to resume: a resumed run keeps the loggers it started with")
        if self.init_from is not None and self.resume:
            raise TrainingError("--init-from does not apply to --resume: a resumed run continues from its own checkpoint")
        if self.init_from is not None and not str(self.init_from).strip():
            raise TrainingError("--init-from needs a run (id or folder, optionally RUN@STEP)")


def split_init_from(spec: str) -> tuple[str, int | None]:
    """``RUN`` or ``RUN@STEP`` -> (run, step or None); a path may hold '@' elsewhere, so only a
    trailing ``@digits`` is a step."""
    run, sep, step = str(spec).rpartition("@")
    if sep and step.isdigit() and run:
        return run, int(step)
    return str(spec), None


def fresh_settings(method: Method, preset: str, steps: int | None, overrides: dict[str, Any] | None,
                   train_overrides: dict[str, Any] | None, config_file: str | None = None) -> tuple[Any, TrainConfig]:
    """A new run's (model config, run settings) from the preset and ``--set`` / ``--train-set``
    (over ``config_file``'s, which errors then name too), type-checked."""
    also = f" (or --config {config_file})" if config_file else ""
    cfg = method.make_config(preset, overrides, f"--set{also}")
    tcfg = TrainConfig.preset(method.train_steps, preset).with_overrides(
        {**(train_overrides or {}), **({"steps": steps} if steps is not None else {})}, f"--train-set{also} TrainConfig")
    return cfg, tcfg


# What a run's config.json holds beside its settings: read and ignored when that file is a --config.
RUN_RECORD_KEYS = frozenset({"format", "run_id", "split_manifest_sha256", "preprocess", "created_at", "device",
                             "world_size", "num_train_samples", "num_val_samples", "status", "updated_at", "steps",
                             "last_step", "final", "evaluations", "init_from"})


@dataclass(frozen=True)
class RunFile(ConfigBase):
    """``ghost train --config FILE`` (YAML, or a run's own ``config.json``): the method, split,
    preset, model-config fields (``config``, partial or whole), run settings (``train``) and the
    loggers (``log``: a list, or a comma list as ``--log`` takes it). A warm-started run's record
    of its start (``init_from``) is not repeated: its ``config`` already holds the start's model
    config; pass ``--init-from`` again for the weights."""

    method: str = ""
    split: str = ""
    preset: str = ""
    config: dict[str, Any] = field(default_factory=dict)
    train: dict[str, Any] = field(default_factory=dict)
    log: list[str] | str | None = None

    @classmethod
    def read(cls, path: str | Path) -> RunFile:
        import json

        import yaml

        p = Path(path)
        try:
            text = p.read_text()
            try:  # JSON first: YAML 1.1 reads JSON's 1e-06 as a string, and a run's config.json has floats so written
                d = json.loads(text)
            except ValueError:
                d = yaml.safe_load(text)
        except OSError as exc:
            raise TrainingError(f"--config {p}: not readable ({exc.strerror or exc})") from None
        except yaml.YAMLError as exc:
            raise TrainingError(f"--config {p}: not YAML ({' '.join(str(exc).split())})") from None
        if isinstance(d, dict) and str(d.get("format", "")).startswith("ghost.run/"):  # a run's config.json
            d = {k: v for k, v in d.items() if k not in RUN_RECORD_KEYS}
        return cls.from_dict(d if d is not None else {}, f"--config {p}:")


@dataclass(frozen=True)
class TrainRequest:
    """``ghost train``'s arguments, resolved: a ``--config`` file under the command line's options."""

    split: str
    preset: str
    overrides: dict[str, Any]
    train_overrides: dict[str, Any]
    log: tuple[str, ...] = ()


def resolve_request(method: Method, config: str | None, split: str | None, preset: str | None,
                    sets: dict[str, Any], train_sets: dict[str, Any], log: list[str] | None = None) -> TrainRequest:
    """The options of a new run: the command line's (``--split``, ``--preset``, ``--set``,
    ``--train-set``, ``--log``) over the ``--config`` file's, over the preset's."""
    f = RunFile.read(config) if config else RunFile()
    if f.method and f.method != method.name:
        raise TrainingError(f"--config {config}: it is a {f.method!r} config, not {method.name!r}; "
                            f"run `ghost train {f.method} --config {config}`")
    try:
        loggers = parse_log(log if log is not None else f.log)
    except TrainingError as exc:
        raise TrainingError(f"--config {config}: {exc}" if log is None else str(exc)) from None
    return TrainRequest(split or f.split, preset or f.preset or "cpu", merge_fields(f.config, sets),
                        merge_fields(f.train, train_sets), loggers)
