"""The task registry. Each task family is its own module in ``sim.tasks`` that calls
:func:`register` at import (dm_control-suite style); adding a family = adding a module."""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ghost_logs.errors import SimError

if TYPE_CHECKING:
    from sim.scene import AlohaScene, Layout


@dataclass(frozen=True)
class TaskStep:
    """One sub-goal step of a task, with a success check over the scene."""

    label: str          # grasp | place | ...
    description: str


class Task:
    """A task: its objects, instruction, randomised layout, ordered steps and per-step checks."""

    name: str = ""
    family: str = ""
    description: str = ""
    steps: tuple[TaskStep, ...] = ()
    variants: tuple[str, ...] = ()   # the objects an episode can target
    robot_data: bool = True          # False: held out for robot data (paper: mug-on-table)

    def instruction(self, variant: str) -> str:
        raise NotImplementedError

    def sample_layout(self, rng: np.random.Generator, variant: str | None = None, layout: str = "default") -> Layout:
        raise NotImplementedError

    def check_step(self, index: int, scene: AlohaScene) -> tuple[bool, str]:
        raise NotImplementedError


_REGISTRY: dict[str, Task] = {}
_LOADED = False


def register(task: Task) -> Task:
    if not task.name or task.name in _REGISTRY:
        raise SimError(f"task name {task.name!r} is empty or registered twice")
    _REGISTRY[task.name] = task
    return task


def _load_families() -> None:
    global _LOADED
    if _LOADED:
        return
    import sim.tasks as pkg

    for mod in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        if mod.name != "base" and not mod.name.startswith("_"):
            importlib.import_module(f"sim.tasks.{mod.name}")
    _LOADED = True


def task_names() -> list[str]:
    _load_families()
    return sorted(_REGISTRY)


def all_tasks() -> list[Task]:
    return [_REGISTRY[n] for n in task_names()]


def get_task(name: str) -> Task:
    _load_families()
    try:
        return _REGISTRY[name]
    except KeyError:
        raise SimError(f"unknown task {name!r}; valid tasks: {', '.join(task_names())} (see `ghost sim tasks`)") from None
