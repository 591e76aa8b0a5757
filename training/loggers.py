"""``ghost train --log``: the rows the trainer writes to ``metrics.parquet`` (same steps, same
values) also go to TensorBoard event files (``W/runs/RUN/tensorboard/``) and/or an offline
Weights & Biases run (``W/runs/RUN/wandb/``, uploaded later, if at all, with ``wandb sync``).

A logger is anything with ``log_scalars(step, scalars)`` and ``close()``; the trainer holds one
(:func:`open_loggers` fans out to the chosen ones). The libraries are imported only when a run
asks for them: ``ghost train`` starts no faster or slower for their being installed.
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Protocol

from ghost_logs.errors import TrainingError

# name -> (module it needs, the pip requirement that provides it; pyproject's `log` extra pins the same)
LOGGERS: dict[str, tuple[str, str]] = {
    "tensorboard": ("tensorboard", "tensorboard==2.21.0"),
    "wandb-offline": ("wandb", "wandb==0.31.0"),
}
WANDB_PROJECT = "ghost-platform"  # the package's name; `wandb sync --project P` files the run elsewhere


class MetricLogger(Protocol):
    def log_scalars(self, step: int, scalars: Mapping[str, float]) -> None: ...

    def close(self) -> None: ...


def parse_log(values: Iterable[str] | str | None) -> tuple[str, ...]:
    """``--log`` values (repeatable, each a comma list; ``none`` for none) as logger names, each
    once, in order; an unknown name or a missing library is one :class:`TrainingError`."""
    items = [values] if isinstance(values, str) else list(values or [])
    names: list[str] = []
    for item in items:
        for name in (n.strip() for n in str(item).split(",")):
            if name and name != "none" and name not in names:
                names.append(name)
    return check_loggers(names)


def check_loggers(names: Iterable[str]) -> tuple[str, ...]:
    """``names``, checked: known, and their library importable (found, not imported)."""
    names = tuple(names)
    for name in names:
        if name not in LOGGERS:
            raise TrainingError(f"--log {name!r}: no such logger; accepted: {', '.join(LOGGERS)} (or none)")
        module, requirement = LOGGERS[name]
        if importlib.util.find_spec(module) is None:
            raise TrainingError(f"--log {name} needs the {module} package, which is not installed: "
                                f"pip install {requirement} (or pip install -e '.[log]')")
    return names


class _Fanout:
    """Several loggers as one (none: a logger that does nothing)."""

    def __init__(self, loggers: list[MetricLogger]) -> None:
        self.loggers = loggers

    def log_scalars(self, step: int, scalars: Mapping[str, float]) -> None:
        numbers = {k: float(v) for k, v in scalars.items() if k != "step" and isinstance(v, int | float)}
        for lg in self.loggers:
            lg.log_scalars(step, numbers)

    def close(self) -> None:
        for lg in self.loggers:
            lg.close()


def open_loggers(names: Iterable[str], run_dir: Path, config: Mapping[str, Any], resume_step: int = 0) -> MetricLogger:
    """The loggers ``names`` of the run in ``run_dir`` (``config``: its resolved settings, with
    ``run_id``); ``resume_step``: the checkpoint a resumed run continues from (0: a new run)."""
    makers = {"tensorboard": lambda: TensorBoardLogger(run_dir, resume_step),
              "wandb-offline": lambda: WandbOfflineLogger(run_dir, config)}
    opened: list[MetricLogger] = []
    try:
        for name in check_loggers(names):
            opened.append(makers[name]())
    except BaseException:
        _Fanout(opened).close()
        raise
    return _Fanout(opened)


class TensorBoardLogger:
    """Scalars in ``run_dir/tensorboard/`` (one events file per session of the run). A resumed run
    marks its first new step as a purge point, so TensorBoard drops what an earlier session logged
    past the checkpoint it continues from (rows metrics.parquet no longer holds either)."""

    def __init__(self, run_dir: Path, resume_step: int = 0) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self._w = SummaryWriter(str(Path(run_dir) / "tensorboard"), purge_step=resume_step + 1 if resume_step else None)

    def log_scalars(self, step: int, scalars: Mapping[str, float]) -> None:
        for tag, value in scalars.items():
            self._w.add_scalar(tag, value, step)
        self._w.flush()  # a live TensorBoard, or a run killed later, sees every row as it is written

    def close(self) -> None:
        self._w.close()


class WandbOfflineLogger:
    """An offline W&B run in ``run_dir/wandb/``, id and name the run's id (a resumed run adds a
    session to the same id), config the run's resolved settings. Never reaches the network: offline
    mode, no error reports, no git, code, requirements or system-metrics capture, no console copy."""

    def __init__(self, run_dir: Path, config: Mapping[str, Any]) -> None:
        # read by wandb when it is imported, before any Settings: offline and quiet whatever the shell says
        os.environ["WANDB_MODE"] = "offline"
        os.environ.setdefault("WANDB_SILENT", "true")
        os.environ.setdefault("WANDB_ERROR_REPORTING", "false")
        import wandb

        settings = wandb.Settings(mode="offline", silent=True, console="off", disable_git=True, disable_code=True,
                                  save_code=False, x_disable_stats=True, x_disable_meta=True,
                                  x_disable_machine_info=True, x_save_requirements=False)
        run_id = str(config["run_id"])
        self._run = wandb.init(dir=str(run_dir), project=WANDB_PROJECT, name=run_id, id=run_id, resume="allow",
                               config=dict(config), settings=settings)

    def log_scalars(self, step: int, scalars: Mapping[str, float]) -> None:
        self._run.log(dict(scalars), step=step)

    def close(self) -> None:
        self._run.finish()
