"""Task families. ``get_task(name)``, ``task_names()``; each family module registers itself."""

from sim.tasks.base import Task, TaskStep, all_tasks, get_task, register, task_names

__all__ = ["Task", "TaskStep", "all_tasks", "get_task", "register", "task_names"]
