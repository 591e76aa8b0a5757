"""``oracle``: π_lo fed the simulator's true next sub-goal (``env.true_subgoals()``) instead of π_hi's.

With ``RolloutConfig.goal_noise_m`` = X > 0 each true sub-goal is displaced by X metres in a random
direction before π_lo sees it: how much goal error π_lo tolerates (``python -m bench.goal_noise``).
Every goal handed to π_lo is logged as a goal prediction (one component, the goal itself), so the
rollout carries the error it was given against the true target.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ghost_logs.errors import TrainingError
from ghost_logs.log.records import GoalPrediction
from training.live.learned import LearnedPolicy, Levels, ckpt
from training.live.policy import GoalTracker
from training.registry import EvalEntry, ExperimentPart, Method

NOISE_STREAM = 0x6E6F6973  # "nois": the displacements' own stream of the trial seed


class OraclePolicy(LearnedPolicy):
    def reset(self, env: Any, obs: Any) -> None:
        super().reset(env, obs)
        # From the trial's seed: a rollout is reproducible, and trials draw independent displacements.
        self.noise_rng = np.random.default_rng([int(env.seed), NOISE_STREAM])
        self.offsets: list[np.ndarray] = []

    def offset(self, index: int) -> np.ndarray:
        """(3,) the displacement of sub-goal ``index``: X metres, uniform direction, drawn once per
        sub-goal in index order. One rigid offset for all 4 keypoints: it models a mis-located
        object (the whole gripper pose goes elsewhere), not a deformed gripper."""
        while len(self.offsets) <= index:
            d = self.noise_rng.normal(size=3)
            self.offsets.append(self.cfg.goal_noise_m * d / np.linalg.norm(d))
        return self.offsets[index]

    def plan(self, goals: GoalTracker) -> tuple[Any, GoalPrediction | None]:
        sg = goals.current
        if sg is None:
            raise TrainingError("the oracle needs the simulator's true sub-goals; this task has none")
        goal = np.asarray(sg.keypoints, dtype=np.float64)
        if self.cfg.goal_noise_m:
            goal = goal + self.offset(goals.index)[None]
        pred = GoalPrediction(step=0, subgoal_index=goals.index, weights=np.ones(1), means=goal[None], sampled=goal,
                              policy=self.name)
        return {"goal": goal}, pred


def _policy(loaded: dict[str, Any], workspace: str, rc: Any) -> OraclePolicy:
    lo = loaded["lo"]
    return OraclePolicy("oracle", Levels.of_run(lo), workspace, rc, ckpt("lo", lo))


METHOD = Method(name="oracle", summary="π_lo with the simulator's true sub-goals (the goal predictor's ceiling)",
                eval_runs={"lo": "lo"}, policy=_policy, uses_goals=True, goal_noise=True,
                experiment=ExperimentPart(evals=(EvalEntry("oracle", {"lo": "lo"}),)))
