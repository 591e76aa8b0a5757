"""The evaluated methods as closed-loop policies: ``reset(env, obs)`` then ``act(obs, goals)``.

Every method's policy is built by its ``Method`` (``training/policies/<name>/``) on these bases;
the learned ones share :class:`ChunkedPolicy` (``training.live.learned``), which re-plans every
``action_horizon`` steps.

:class:`GoalTracker` follows the simulator's true sub-goals (``sim.oracle.true_subgoals(env)``) through the
rollout: it gives the oracle its goal and every logged goal prediction its true target. Given the
target's state each step (pick-and-place tasks), the current sub-goal is the one the closed-loop
expert would head for from there (``sim.oracle.PickPlaceGoals``, the rule ``ghost relabel``
labels with): after a close on air the grasp again, moved with a pushed target.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ghost_logs.log.records import GoalPrediction, StepOutcome, SubGoal


@dataclass
class Decision:
    """One step's action (10,) and, when the policy predicted a goal at this step, the prediction."""

    action: np.ndarray
    goal: GoalPrediction | None = None


@dataclass
class Timings:
    """Wall-clock inference time, summed over the rollout, per policy level."""

    hi_s: float = 0.0
    hi_calls: int = 0
    lo_s: float = 0.0
    lo_calls: int = 0

    def as_extra(self, steps: int) -> dict[str, str]:
        """Episode-record fields (``extra.*``): per executed step (amortised) and per call, ms."""
        n = max(steps, 1)
        out = {"hi_calls": str(self.hi_calls), "lo_calls": str(self.lo_calls),
               "hi_ms_per_step": f"{1e3 * self.hi_s / n:.4f}", "lo_ms_per_step": f"{1e3 * self.lo_s / n:.4f}"}
        if self.hi_calls:
            out["hi_ms_per_call"] = f"{1e3 * self.hi_s / self.hi_calls:.4f}"
        if self.lo_calls:
            out["lo_ms_per_call"] = f"{1e3 * self.lo_s / self.lo_calls:.4f}"
        return out


class timed:
    """``with timed(timings, "hi"): ...`` adds the block's wall time to ``timings.hi_s``."""

    def __init__(self, timings: Timings, level: str) -> None:
        self.t, self.level = timings, level

    def __enter__(self) -> None:
        self.t0 = time.perf_counter()

    def __exit__(self, *exc: object) -> None:
        dt = time.perf_counter() - self.t0
        setattr(self.t, f"{self.level}_s", getattr(self.t, f"{self.level}_s") + dt)
        setattr(self.t, f"{self.level}_calls", getattr(self.t, f"{self.level}_calls") + 1)


class GoalTracker:
    """Which of the expert's planned sub-goals is next, as the rollout goes.

    Sub-goals come from gripper events (grasp at close, release at open, then the final pose).
    With the target's state (``update(..., state=sim.oracle.target_state(env))``, a pick-and-place
    demonstration): the sub-goal the closed-loop expert heads for from that state — the place
    while the target is held, the withdrawal once it is placed, otherwise the grasp moved with the
    target (``sim.oracle.PickPlaceGoals.next_from``); it may go back (a drop, a close on air).
    Without: progress — sub-goal ``i`` counts as reached when the gripper base and grasp centre are
    within ``tol_m`` of it with the gripper in that sub-goal's state (closed after a grasp, open
    after a release), or — for a grasp — when the sim's grasp check succeeds. The last sub-goal
    stays current.
    """

    def __init__(self, subgoals: list[SubGoal], tol_m: float) -> None:
        self.subgoals = sorted(subgoals, key=lambda s: s.step)
        self.tol_m = tol_m
        self.index = 0
        self._roles = None
        if self.subgoals:
            from sim.oracle import PickPlaceGoals

            self._roles = PickPlaceGoals.of(self.subgoals)
        self._start: Any = None                # the target's state at the first update
        self._moved: SubGoal | None = None     # the current sub-goal as the state places it

    @property
    def follows_state(self) -> bool:
        """Whether :meth:`update` uses the target's state (a pick-and-place demonstration)."""
        return self._roles is not None

    @property
    def current(self) -> SubGoal | None:
        if self._moved is not None:
            return self._moved
        return self.subgoals[self.index] if self.subgoals else None

    def update(self, obs: Any, statuses: list[StepOutcome], state: Any = None) -> int:
        if state is not None and self._roles is not None:
            return self._update_from_state(state)
        self._moved = None
        grasp_ok = any(s.success and s.label == "grasp" for s in statuses)
        while self.index < len(self.subgoals) - 1:
            sg = self.subgoals[self.index]
            kp = np.asarray(obs.keypoints, dtype=np.float64)
            near = max(np.linalg.norm(kp[0] - sg.keypoints[0]), np.linalg.norm(kp[3] - sg.keypoints[3])) < self.tol_m
            if sg.label == "grasp":
                reached = grasp_ok or (near and bool(obs.gripper_closed))
            elif sg.label == "release":
                reached = near and not bool(obs.gripper_closed)
            else:
                reached = near
            if not reached:
                break
            self.index += 1
        return self.index

    def _update_from_state(self, state: Any) -> int:
        if self._start is None:
            self._start = state
        nxt = self._roles.next_from(state, self._start)  # type: ignore[union-attr]
        if nxt is not None:  # tipped or fallen: nothing the expert can do; the last sub-goal stays
            self.index, kp = nxt
            self._moved = replace(self.subgoals[self.index], keypoints=kp)
        return self.index


@dataclass
class Policy:
    """Base of every method: a name, the checkpoints it runs, its inference timings."""

    name: str
    checkpoint: str = ""
    timings: Timings = field(default_factory=Timings)
    uses_goals: bool = False         # needs the true sub-goals (oracle) or logs goal predictions (ghost)

    def reset(self, env: Any, obs: Any) -> None:
        self.timings = Timings()

    def act(self, obs: Any, goals: GoalTracker) -> Decision:
        raise NotImplementedError


class ChunkedPolicy(Policy):
    """A learned policy that predicts a chunk of actions, executes ``horizon`` of them, re-plans.

    Subclasses implement :meth:`plan` (π_hi or nothing; returns the goal handed to the low level
    and the prediction to log) and :meth:`chunk` (the low level: (T, 10) absolute actions).
    ``history`` holds the last ``obs_horizon`` observations, oldest first.
    """

    def __init__(self, name: str, checkpoint: str, horizon: int, obs_horizon: int = 2) -> None:
        super().__init__(name=name, checkpoint=checkpoint)
        self.horizon, self.obs_horizon = horizon, obs_horizon
        self.history: list[Any] = []
        self.queue: list[np.ndarray] = []

    def reset(self, env: Any, obs: Any) -> None:
        super().reset(env, obs)
        self.env = env
        self.history, self.queue = [], []

    def plan(self, goals: GoalTracker) -> tuple[Any, GoalPrediction | None]:
        return None, None

    def chunk(self, goal: Any) -> np.ndarray:
        raise NotImplementedError

    def act(self, obs: Any, goals: GoalTracker) -> Decision:
        self.history = ([*self.history, obs])[-self.obs_horizon:]
        while len(self.history) < self.obs_horizon:  # the first step repeats itself, as training pads
            self.history.insert(0, self.history[0])
        pred = None
        if not self.queue:
            goal, pred = self.plan(goals)
            actions = np.asarray(self.chunk(goal), dtype=np.float64)
            if actions.ndim != 2 or actions.shape[1] != 10 or len(actions) == 0:
                raise ValueError(f"{self.name}: the low level returned actions of shape {actions.shape}, expected (T, 10)")
            self.queue = list(actions[: self.horizon])
        return Decision(self.queue.pop(0), pred)
