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
class RecoveryConfig:
    """Recovery demonstrations and the closed-loop expert's bounds (docs/sim.md, "Recovery demos").

    ``miss_prob``: chance that the expert's first grasp of an episode is a deliberate miss (it
    closes beside and above the object, then re-grasps); 0 keeps the human's own default
    (``HumanConfig.miss_prob``). ``dart_noise_m``: std of the Gaussian noise added per step to the
    executed action's position (DART), with ``dart_noise_m / dart_lever_m`` rad on its rotation
    and none on the gripper; the clean action is logged on ``/action/expert``.
    ``max_grasp_attempts``: closes on the object (deliberate misses not counted) before the
    expert reports that it cannot finish.
    """

    miss_prob: float = 0.0
    dart_noise_m: float = 0.0
    dart_lever_m: float = 0.1
    max_grasp_attempts: int = 3

    def __post_init__(self) -> None:
        if not (isinstance(self.miss_prob, int | float) and 0 <= self.miss_prob <= 1):
            raise SimError(f"miss probability must lie in [0, 1], got {self.miss_prob!r}")
        if not (isinstance(self.dart_noise_m, int | float) and 0 <= self.dart_noise_m < 0.1):
            raise SimError(f"DART noise must be a std in metres in [0, 0.1), got {self.dart_noise_m!r}")
        if not self.dart_lever_m > 0:
            raise SimError(f"dart_lever_m must be > 0, got {self.dart_lever_m!r}")
        n = self.max_grasp_attempts
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise SimError(f"max_grasp_attempts must be a positive integer, got {n!r}")

    @property
    def is_default(self) -> bool:
        return self == RecoveryConfig()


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
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    settle_steps: int = 20           # control steps before the first observation (arm reaches its start pose)
    max_steps: int = 400
    layout: str = "default"
    background_writer: bool = True   # encode step k on a thread while step k+1 is simulated

    def __post_init__(self) -> None:
        if self.settle_steps < 0 or self.max_steps < 10:
            raise SimError(f"settle_steps must be >= 0 and max_steps >= 10, got {self.settle_steps}, {self.max_steps}")
        if self.layout not in LAYOUTS:
            raise SimError(f"layout {self.layout!r} is not valid; choose one of {', '.join(LAYOUTS)}")


def effective_miss_prob(cfg: EpisodeConfig, embodiment: str) -> float:
    """Chance of a deliberate first miss: the recorder's option, else the human's own default."""
    rec = cfg.recovery.miss_prob
    return float(rec if rec > 0 or embodiment != "human" else cfg.human.miss_prob)


def check_seed(seed: Any, what: str = "seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= int(seed) <= MAX_SEED:
        raise SimError(f"{what} {seed!r} is not valid: use an integer from 0 to {MAX_SEED}")
    return int(seed)
