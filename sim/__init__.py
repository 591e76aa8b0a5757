"""The simulated ALOHA: tasks, the closed-loop env, its scripted demonstrators, the recorder.

The public names are importable from here (``from sim import SimEnv, EpisodeConfig``) and load
their module on first use, so ``import sim`` stays light. Importing ``sim`` first chooses MuJoCo's
OpenGL backend when ``MUJOCO_GL`` is unset on a headless machine (:mod:`sim.gl`): it must happen
before anything imports ``mujoco``, and every module of the sim is imported through this package.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ghost_logs.lazy import lazy_exports
from sim.gl import configure as _configure_gl

_configure_gl()

if TYPE_CHECKING:
    from sim.closed_loop import Expert
    from sim.config import MAX_SEED, EpisodeConfig, RecoveryConfig, TrackerConfig, check_seed
    from sim.env import SIM_EPOCH_NS, SimEnv
    from sim.episode import EpisodeResult, run_episode
    from sim.expert import ExpertConfig
    from sim.human import HumanConfig
    from sim.info import episode_id, episode_info
    from sim.logging import write_observation
    from sim.model import EMBODIMENTS, SceneConfig
    from sim.observation import Observation
    from sim.oracle import true_subgoals
    from sim.record import (
        RecordedEpisode,
        RecordingInterrupted,
        RecordJob,
        episode_path,
        episode_seeds,
        record_episodes,
    )
    from sim.tasks import Task, all_tasks, get_task, task_names

# public name -> the module that defines it
_LAZY = {
    "Expert": "sim.closed_loop",
    **dict.fromkeys(("MAX_SEED", "EpisodeConfig", "RecoveryConfig", "TrackerConfig", "check_seed"), "sim.config"),
    **dict.fromkeys(("SIM_EPOCH_NS", "SimEnv"), "sim.env"),
    **dict.fromkeys(("EpisodeResult", "run_episode"), "sim.episode"),
    "ExpertConfig": "sim.expert",
    "HumanConfig": "sim.human",
    **dict.fromkeys(("episode_id", "episode_info"), "sim.info"),
    "write_observation": "sim.logging",
    **dict.fromkeys(("EMBODIMENTS", "SceneConfig"), "sim.model"),
    "Observation": "sim.observation",
    "true_subgoals": "sim.oracle",
    **dict.fromkeys(("RecordedEpisode", "RecordingInterrupted", "RecordJob", "episode_path", "episode_seeds",
                     "record_episodes"), "sim.record"),
    **dict.fromkeys(("Task", "all_tasks", "get_task", "task_names"), "sim.tasks"),
}

__all__ = [
    "EMBODIMENTS", "EpisodeConfig", "EpisodeResult", "Expert", "ExpertConfig", "HumanConfig", "MAX_SEED",
    "Observation", "RecordJob", "RecordedEpisode", "RecordingInterrupted", "RecoveryConfig", "SIM_EPOCH_NS",
    "SceneConfig",
    "SimEnv", "Task", "TrackerConfig", "all_tasks", "check_seed", "episode_id", "episode_info",
    "episode_path", "episode_seeds", "get_task", "record_episodes", "run_episode", "task_names",
    "true_subgoals", "write_observation",
]


__getattr__, __dir__ = lazy_exports("sim", globals(), _LAZY)
