"""The evaluation job's configuration: one dataclass, validated, CPU-sized defaults."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any

from ghost_logs.errors import TrainingError
from training.configbase import ConfigBase

# How the runner tracks the true sub-goals (part of a goal-using method's rollout folder): from the
# target's state since the closed-loop expert's rule (training.live.policy.GoalTracker), so an
# evaluation made with progress tracking is never resumed into.
GOAL_TRACKING = "state"


@dataclass
class RolloutConfig(ConfigBase):
    """How one rollout runs. ``max_steps`` at 15 Hz: 300 steps = 20 s of sim time (the scripted
    expert needs ~120-200 for pick-and-place)."""

    max_steps: int = 300
    action_horizon: int = 8          # actions of each predicted chunk executed before re-planning
    top_k: int = 5                   # GMM components logged per goal prediction
    width: int = 160                 # camera resolution of the rendered rollout, pixels
    height: int = 120
    subgoal_tol_m: float = 0.03      # oracle / true-goal tracking: a sub-goal counts as reached within this
    goal_noise_m: float = 0.0        # the oracle's true goals displaced this far (methods with Method.goal_noise)
    hi_replan: str = "chunk"         # when a high level re-predicts: every chunk (the paper), or "gripper": only
                                     # after the gripper opened or closed (a sub-goal's goal held until its event)
    device: str = "cpu"
    torch_threads: int = 1           # per rollout process: two threads per process oversubscribe shared cores

    def __post_init__(self) -> None:
        if self.torch_threads < 1:
            raise TrainingError(f"torch_threads must be >= 1, got {self.torch_threads}")
        if not 10 <= self.max_steps <= 100_000:
            raise TrainingError(f"max_steps must lie in [10, 100000], got {self.max_steps}")
        if not 1 <= self.action_horizon <= 64:
            raise TrainingError(f"action_horizon must lie in [1, 64], got {self.action_horizon}")
        if not 1 <= self.top_k <= 64:
            raise TrainingError(f"top_k must lie in [1, 64], got {self.top_k}")
        if not self.subgoal_tol_m > 0:
            raise TrainingError(f"subgoal_tol_m must be positive, got {self.subgoal_tol_m}")
        if isinstance(self.goal_noise_m, bool) or not isinstance(self.goal_noise_m, int | float) \
                or not math.isfinite(self.goal_noise_m) or self.goal_noise_m < 0:
            raise TrainingError(f"goal_noise_m must be a finite distance >= 0 in metres, got {self.goal_noise_m!r}")
        self.goal_noise_m = float(self.goal_noise_m)
        if self.hi_replan not in ("chunk", "gripper"):
            raise TrainingError(f"hi_replan must be 'chunk' or 'gripper', got {self.hi_replan!r}")

    @classmethod
    def paper(cls) -> RolloutConfig:
        """The paper executes the low level's chunk of 16 for 8 steps; bigger images on a GPU."""
        return cls(max_steps=450, width=320, height=240, device="cuda")


@dataclass
class EvalSpec(ConfigBase):
    """What ``ghost eval`` evaluates: a method, its runs (role -> run id or folder), a label."""

    method: str
    runs: dict[str, str] = field(default_factory=dict)
    label: str = ""                  # report row name; default: the method
    rollout: RolloutConfig = field(default_factory=RolloutConfig)

    def __post_init__(self) -> None:
        from training.registry import evaluable, get_method

        if self.method not in evaluable():
            raise TrainingError(f"unknown method {self.method!r}; choose one of {', '.join(evaluable())}")
        need = tuple(get_method(self.method).eval_runs or {})  # the roles of the trained runs it needs
        missing = [r for r in need if not self.runs.get(r)]
        if missing:
            flags = " ".join(f"--{r} RUN" for r in missing)
            raise TrainingError(f"method {self.method!r} needs trained runs: pass {flags}")
        extra = sorted(set(k for k, v in self.runs.items() if v) - set(need))
        if extra:
            raise TrainingError(f"method {self.method!r} does not use --{' --'.join(extra)}; drop it")
        noise = self.rollout.goal_noise_m
        if noise and not get_method(self.method).goal_noise:
            takes = [n for n in evaluable() if get_method(n).goal_noise]
            raise TrainingError(f"--goal-noise-m {noise:g}: method {self.method!r} follows no true goals to displace; "
                                f"it applies to {', '.join(takes) or 'no method'}")
        self.runs = {k: str(v) for k, v in self.runs.items() if v}
        self.label = self.label or (f"{self.method}-noise{noise:g}" if noise else self.method)
        if not self.label.replace("-", "").replace("_", "").replace(".", "").isalnum() or self.label.startswith("."):
            raise TrainingError(f"label {self.label!r} must be letters, digits, '-', '_' or '.'")

    def tag(self, checkpoints: str) -> str:
        """8 hex digits naming this (method, checkpoints, rollout config): the rollout folder, so a
        changed checkpoint or setting never resumes into an earlier evaluation's files."""
        r = {k: v for k, v in asdict(self.rollout).items() if k not in ("device", "torch_threads")}  # where, not what
        if not r["goal_noise_m"]:  # no noise is the evaluation it always was: its folder stays the same
            del r["goal_noise_m"]
        if r["hi_replan"] == "chunk":  # likewise the default re-planning
            del r["hi_replan"]
        from training.registry import get_method

        k: dict[str, Any] = {"m": self.method, "c": checkpoints, "r": r}
        if get_method(self.method).uses_goals:  # the true sub-goals it follows or is scored against
            k["t"] = GOAL_TRACKING
        key = json.dumps(k, sort_keys=True)
        return hashlib.sha256(key.encode()).hexdigest()[:8]
