"""``ghost``: π_hi predicts the next sub-goal before every chunk; π_lo, conditioned on that goal's
heatmaps, predicts the chunk of which ``action_horizon`` actions run. π_hi's predictions are
logged with the simulator's true sub-goal beside them. With the rollout's ``hi_replan="gripper"``
π_hi predicts again only once the gripper has opened or closed since its last call; until then π_lo
keeps the goal it was given (an ablation of the paper's per-chunk re-planning)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ghost_logs.log.records import GoalPrediction
from training.live.learned import LearnedPolicy, Levels, ckpt
from training.live.policy import GoalTracker, timed
from training.registry import EvalEntry, ExperimentPart, Method


class GhostPolicy(LearnedPolicy):
    def reset(self, env: Any, obs: Any) -> None:
        super().reset(env, obs)
        self._held: tuple[bool, dict[str, Any]] | None = None  # (gripper closed when predicted, the goal)

    def plan(self, goals: GoalTracker) -> tuple[Any, GoalPrediction | None]:
        closed = bool(self.history[-1].gripper_closed)
        if self.cfg.hi_replan == "gripper" and self._held is not None and self._held[0] == closed:
            return self._held[1], None  # same sub-goal phase: keep its goal, log no new prediction
        with timed(self.timings, "hi"):
            batch = self.inputs.hi_batch(self.levels.hi_pre, self.history[-1])
            out = self.levels.hi.predict_goal(batch, k=self.cfg.top_k, generator=self.gen)
            w = out.weights[0].double().cpu().numpy()
            means = out.means[0].double().cpu().numpy()
            sample = out.sample[0].double().cpu().numpy()
        pred = GoalPrediction(step=0, subgoal_index=0, weights=np.clip(w, 0, None) / max(1.0, float(w.sum())),
                              means=means, sampled=sample)
        self._held = (closed, {"goal": sample})
        return {"goal": sample}, pred


def _policy(loaded: dict[str, Any], workspace: str, rc: Any) -> GhostPolicy:
    hi, lo = loaded["hi"], loaded["lo"]
    levels = Levels.of_run(lo)
    levels.hi, levels.hi_pre = hi.model, hi.preprocess
    return GhostPolicy("ghost", levels, workspace, rc, f"{ckpt('hi', hi)},{ckpt('lo', lo)}")


METHOD = Method(name="ghost", summary="GHOST: π_hi's predicted sub-goals feeding π_lo",
                eval_runs={"hi": "hi", "lo": "lo"}, policy=_policy, uses_goals=True,
                experiment=ExperimentPart(evals=(EvalEntry("ghost-robot", {"hi": "hi-robot", "lo": "lo"}),
                                                 EvalEntry("ghost-human", {"hi": "hi-human", "lo": "lo"},
                                                           latency="measured"))))
