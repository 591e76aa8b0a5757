"""Settings of one simulated episode: the scene, the demonstrators, the tracker, the layout."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ghost_logs.errors import SimError
from sim.expert import ExpertConfig
from sim.human import HumanConfig
from sim.model import SceneConfig

MAX_SEED = 2**32 - 1
LAYOUTS = ("default", "paper")


@dataclass
class TrackerConfig:
    """Simulated hand tracker (human demos): Gaussian noise and dropouts flagged by low confidence."""

    noise_m: float = 0.01            # std per axis of each keypoint
    dropout_prob: float = 0.02       # chance per step that tracking drops out
    dropout_steps: tuple[int, int] = (2, 6)
    dropout_confidence: float = 0.1  # confidence during a dropout (1 = sure)

    def __post_init__(self) -> None:
        if self.noise_m < 0:
            raise SimError(f"tracker noise_m must be >= 0, got {self.noise_m}")
        if not 0 <= self.dropout_prob <= 1:
            raise SimError(f"tracker dropout_prob must lie in [0, 1], got {self.dropout_prob}")
        if not 0 <= self.dropout_confidence <= 1:
            raise SimError(f"tracker dropout_confidence must lie in [0, 1], got {self.dropout_confidence}")


@dataclass
class EpisodeConfig:
    """Everything that shapes one episode. CPU-sized defaults.

    ``layout``: ``default`` (both receptacles, props of both kinds) or ``paper`` (the paper's one
    receptacle at the centre-back, props of the task's kind only); see docs/sim.md.
    """

    scene: SceneConfig = field(default_factory=SceneConfig)
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    human: HumanConfig = field(default_factory=HumanConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    settle_steps: int = 20           # control steps before the first observation (arm reaches its start pose)
    max_steps: int = 400
    layout: str = "default"
    background_writer: bool = True   # encode step k on a thread while step k+1 is simulated

    def __post_init__(self) -> None:
        if self.settle_steps < 0 or self.max_steps < 10:
            raise SimError(f"settle_steps must be >= 0 and max_steps >= 10, got {self.settle_steps}, {self.max_steps}")
        if self.layout not in LAYOUTS:
            raise SimError(f"layout {self.layout!r} is not valid; choose one of {', '.join(LAYOUTS)}")


def check_seed(seed: Any, what: str = "seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= int(seed) <= MAX_SEED:
        raise SimError(f"{what} {seed!r} is not valid: use an integer from 0 to {MAX_SEED}")
    return int(seed)
