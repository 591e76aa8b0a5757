"""The method registry: every trainable or evaluable method is one :class:`Method` object, exported
as ``METHOD`` by its package, and everything else (the trainer, ``ghost train``, ``ghost eval``,
the experiment) iterates over :func:`methods`; no other module names a method.

Where methods come from, in this order (a later one with a taken name is refused):

1. the packages under ``training/policies/`` that export ``METHOD`` (found by scanning, so a new
   folder there is a new method);
2. the ``ghost.policies`` entry-point group (installed packages: ``name = "pkg.module"``);
3. the environment variable ``GHOST_POLICIES``: comma-separated module names (importable, e.g.
   from ``PYTHONPATH``) for local policies that are not installed.
"""

from __future__ import annotations

import importlib
import logging
import os
import pkgutil
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from ghost_logs.errors import TrainingError

ENV_VAR = "GHOST_POLICIES"
ENTRY_POINT_GROUP = "ghost.policies"
PRESETS = ("cpu", "paper")


@dataclass(frozen=True)
class DataRequest:
    """What a method's ``datasets`` builds from: the split's episodes (parts ``train`` / ``val``),
    the workspace (a folder, or the URL of one on object storage), the validation stride, whether
    to show progress, and the frame-cache shard (local rank, local rank count: under torchrun
    each rank of a machine decodes its share of the episodes, ``training.frame_cache.CacheShard``)."""

    episodes: list[Any]
    workspace: Path | str
    val_stride: int = 5
    progress: bool = True
    shard: tuple[int, int] = (0, 1)

    def part(self, name: str) -> list[Any]:
        return [e for e in self.episodes if e.part == name]


@dataclass(frozen=True)
class RunRecipe:
    """One training run of the paper's protocol (``training.eval.experiment``), of its method."""

    name: str                        # the run's name in the protocol, e.g. "hi-robot"
    split: str                       # the protocol's split: "exp-robot" | "exp-robot-human"
    steps_key: str                   # the ExperimentConfig.train_steps entry that sets its length
    order: int = 9                   # scheduling: lower first (the longest and blocking runs)
    after: str = ""                  # a protocol run it is built on (trained before it)
    # (model_overrides by method, finished runs by name) -> its model-config overrides
    overrides: Callable[[Mapping[str, dict], Mapping[str, str]], dict[str, Any]] | None = None


@dataclass(frozen=True)
class EvalEntry:
    """One row of the protocol's table: a label evaluated with this method from protocol runs."""

    label: str
    runs: Mapping[str, str] = field(default_factory=dict)  # eval role -> protocol run name
    default: bool = True             # part of the default protocol
    latency: str = ""                # "measured" | "baseline": the latency stage's two sides


@dataclass(frozen=True)
class ExperimentPart:
    """A method's share of the paper's protocol: its runs, its rows, its run lengths and sizes."""

    runs: tuple[RunRecipe, ...] = ()
    evals: tuple[EvalEntry, ...] = ()
    steps: Mapping[str, int] = field(default_factory=dict)              # train_steps entries (default protocol)
    overrides: Mapping[str, dict] = field(default_factory=dict)         # model_overrides of the default protocol
    paper_steps: Mapping[str, int] = field(default_factory=dict)        # ... of --protocol paper (else ``steps``)
    quick_steps: Mapping[str, int] = field(default_factory=dict)        # ... of the --quick protocol
    quick_overrides: Mapping[str, dict] = field(default_factory=dict)   # model_overrides of --quick


@dataclass(frozen=True)
class Method:
    """One method. Trainable ones have ``config_cls``; evaluable ones ``eval_runs`` and ``policy``.

    - ``presets``: preset name -> config factory (``cpu``, the default, and ``paper``);
    - ``model(cfg, stats)`` -> ``nn.Module`` (the checkpoint's weights load into it);
    - ``preprocess(cfg)`` -> the ``PreprocessConfig`` of the live and training inputs;
    - ``datasets(cfg, DataRequest)`` -> (train, val or None), building only the keys ``keys(cfg)`` names;
    - ``needs_runs(cfg)`` -> field -> run id this run is built on (MimicPlay's planner run);
    - ``prepare(model, cfg, workspace)``: before a fresh run's first step (load what it builds on);
    - ``eval_runs``: ``ghost eval`` role (``--hi``/``--lo``/``--run``) -> the method of that run;
    - ``policy(loaded, workspace, rollout_cfg)`` -> the closed-loop policy (``select_action`` =
      ``act``), ``loaded`` being role -> ``training.runs.LoadedPolicy``;
    - ``robot_only(cfg)``: its datasets read the split's robot episodes only (actions), so only
      those must have the cameras it reads;
    - ``experiment``: its runs and rows in the paper's protocol.
    """

    name: str
    summary: str
    config_cls: type | None = None
    presets: Mapping[str, Callable[[], Any]] = field(default_factory=dict)
    train_steps: int = 1500                       # the cpu preset's run length
    model: Callable[[Any, dict[str, Any]], Any] | None = None
    preprocess: Callable[[Any], Any] | None = None
    datasets: Callable[[Any, DataRequest], tuple[Any, Any]] | None = None
    keys: Callable[[Any], tuple[str, ...]] = lambda cfg: ()  # cfg -> the batch keys the model reads
    needs_runs: Callable[[Any], dict[str, str]] = lambda cfg: {}
    prepare: Callable[[Any, Any, Path], None] | None = None
    eval_runs: Mapping[str, str] | None = None
    policy: Callable[[dict[str, Any], str, Any], Any] | None = None
    uses_goals: bool = False                      # needs the simulator's true sub-goals in a rollout
    goal_noise: bool = False                      # its policy displaces the true goals by RolloutConfig.goal_noise_m
    robot_only: Callable[[Any], bool] = lambda cfg: False  # cfg -> its datasets read robot episodes only
    offline_eval: str = ""                        # its held-out command: "eval-goals" | "eval-actions" | ""
    experiment: ExperimentPart = field(default_factory=ExperimentPart)

    @property
    def trainable(self) -> bool:
        return self.config_cls is not None

    @property
    def evaluable(self) -> bool:
        return self.policy is not None and self.eval_runs is not None

    def make_config(self, preset: str = "cpu", overrides: dict[str, Any] | None = None, where: str = "--set") -> Any:
        if not self.trainable:
            raise TrainingError(f"method {self.name!r} is not trained (it is evaluated from other runs)")
        if preset not in self.presets:
            raise TrainingError(f"--preset {preset!r} is not one of {', '.join(self.presets)} for {self.name!r}")
        return self.presets[preset]().with_overrides(overrides, f"{where} {self.config_cls.__name__}")  # type: ignore[union-attr]

    def config_from_dict(self, d: dict[str, Any]) -> Any:
        return self.config_cls.from_dict(d)  # type: ignore[union-attr]


_CACHE: tuple[str, dict[str, Method]] | None = None  # ($GHOST_POLICIES, methods)


def _from_module(modname: str, source: str) -> Method:
    try:
        mod = importlib.import_module(modname)
    except ImportError as exc:
        raise TrainingError(f"policy module {modname!r} ({source}) does not import: {exc}") from None
    m = getattr(mod, "METHOD", None)
    if not isinstance(m, Method):
        raise TrainingError(f"policy module {modname!r} ({source}) exports no METHOD (a training.registry.Method)")
    return m


def _discover() -> dict[str, Method]:
    import training.policies as pkg

    found: list[tuple[str, str]] = []
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        if info.ispkg and hasattr(importlib.import_module(f"training.policies.{info.name}"), "METHOD"):
            found.append((f"training.policies.{info.name}", "training/policies"))
    found += [(ep.value, f"entry point {ENTRY_POINT_GROUP}:{ep.name}") for ep in entry_points(group=ENTRY_POINT_GROUP)]
    found += [(m.strip(), f"${ENV_VAR}") for m in os.environ.get(ENV_VAR, "").split(",") if m.strip()]
    out: dict[str, Method] = {}
    for modname, source in found:
        try:
            m = _from_module(modname, source)
        except TrainingError as exc:
            if source == "training/policies":
                raise
            # a broken plugin must not take the built-in methods (and every command) down with it
            logging.getLogger("ghost_logs.training.registry").warning("%s; its method is not available", exc)
            continue
        if m.name in out and out[m.name] is not m:
            raise TrainingError(f"method name {m.name!r} ({modname}, {source}) is already taken; rename one of them")
        out[m.name] = m
    return out


def methods(refresh: bool = False) -> dict[str, Method]:
    """Every registered method by name (discovered once per process and value of ``$GHOST_POLICIES``;
    ``refresh`` rescans)."""
    global _CACHE
    env = os.environ.get(ENV_VAR, "")
    if _CACHE is None or refresh or _CACHE[0] != env:
        _CACHE = (env, _discover())
    return _CACHE[1]


def trainable() -> list[str]:
    return sorted(n for n, m in methods().items() if m.trainable)


def evaluable() -> list[str]:
    return sorted(n for n, m in methods().items() if m.evaluable)


def get_method(name: str) -> Method:
    m = methods().get(name)
    if m is None:
        raise TrainingError(f"unknown method {name!r}; methods are {', '.join(sorted(methods()))} "
                            f"(a new one: a package exporting METHOD, named in ${ENV_VAR})")
    return m
