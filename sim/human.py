"""The simulated human demonstrator: the same sub-goal structure as the robot's teleoperator
(approach, grasp, lift, transport, place, release, retreat), its own behaviour."""

from __future__ import annotations

import numpy as np

from sim.expert import ExpertConfig, Planner
from sim.scene import AlohaScene


class HumanPlanner(Planner):
    def __init__(self, scene: AlohaScene, rng: np.random.Generator, cfg: ExpertConfig) -> None:
        super().__init__(scene, rng, cfg, human=True)
