"""The episode record of a simulated episode, and its deterministic id.

The id is a uuid5 of everything that decides the episode's data: task, embodiment, seed, the
requested variant, the layout, the scene / expert / tracker settings and the software's major
version. The same settings give the same id (a re-recording is the same episode); other settings
give another id (not taken for a duplicate).
"""

from __future__ import annotations

import json
import uuid
from dataclasses import asdict
from typing import TYPE_CHECKING

from ghost_logs.log.records import EpisodeInfo
from ghost_logs.version import SOFTWARE_VERSION
from sim.config import effective_miss_prob

if TYPE_CHECKING:
    from sim.config import EpisodeConfig
    from sim.model import Layout
    from sim.tasks import Task

EPISODE_NAMESPACE = uuid.UUID("5b0c6a52-3f0e-4f43-9d1e-6f1d2a9c0b17")


def software_major_version() -> str:
    return SOFTWARE_VERSION.split(".")[0]


def data_settings(embodiment: str, cfg: EpisodeConfig, variant: str | None) -> dict[str, object]:
    """The settings that change an episode's data (not e.g. whether encoding runs on a thread)."""
    d: dict[str, object] = {
        "scene": asdict(cfg.scene), "expert": asdict(cfg.expert), "layout": cfg.layout,
        "settle_steps": cfg.settle_steps, "max_steps": cfg.max_steps, "variant": variant or "",
        "software_major": software_major_version(),
    }
    if not cfg.recovery.is_default:  # absent at its default: the ids of plain demonstrations stay as they were
        d["recovery"] = asdict(cfg.recovery)
    if embodiment == "human":
        d["tracker"] = asdict(cfg.tracker)
        d["human"] = asdict(cfg.human)
    else:
        from sim.model import robot_drawing  # the arm meshes are drawn simplified: the images depend on it

        d["robot_drawing"] = robot_drawing()
    return d


def episode_id(task: str, embodiment: str, seed: int, cfg: EpisodeConfig, variant: str | None) -> str:
    settings = json.dumps(data_settings(embodiment, cfg, variant), sort_keys=True, default=list)
    return str(uuid.uuid5(EPISODE_NAMESPACE, f"{task}/{embodiment}/{seed}/{settings}"))


def episode_info(task: Task, embodiment: str, seed: int, layout: Layout, cfg: EpisodeConfig,
                 variant: str | None = None) -> EpisodeInfo:
    human = embodiment == "human"
    extra = {"family": task.family, "receptacle": layout.receptacle, "layout": layout.name,
             "receptacles": json.dumps({n: [round(v, 4) for v in xy] for n, xy in sorted(layout.receptacles.items())})}
    if (p := effective_miss_prob(cfg, embodiment)) > 0:
        extra["miss_prob"] = repr(p)
    if cfg.recovery.dart_noise_m > 0:
        extra["dart_noise_m"] = repr(float(cfg.recovery.dart_noise_m))
    return EpisodeInfo(
        kind="human" if human else "teleop",
        embodiment="human-hand" if human else "aloha-right",
        task=task.name, instruction=task.instruction(layout.target), objects=list(layout.props),
        variant=layout.target, source="sim", fps=cfg.scene.control_hz, seed=seed,
        operator="simulated-human" if human else "scripted-expert",
        episode_id=episode_id(task.name, embodiment, seed, cfg, variant),
        extra=extra,
    )
