"""Synthetic policy rollouts: episodes of kind ``rollout`` with known step outcomes and goal predictions.

They carry exactly the records a real rollout runner writes (``EpisodeInfo(kind="rollout",
policy, checkpoint, seed)``, ``/policy/goal`` ``GoalPrediction``s with top-K weights, means, the
sampled and the true goal, ``/events`` ``StepOutcome``s as they happen, the final
``EpisodeOutcome`` with its failure reason), through the public ``EpisodeWriter``, so pages and
reports built on them need no change for real rollouts. What each one holds is decided by its
:class:`RolloutSpec`, so a test can compute the expected numbers from the spec alone:

- task steps ``0 .. steps_completed - 1`` succeed at their sub-goal's step; if
  ``steps_completed < steps_total`` the next one fails there with ``failure_reason`` and the
  rollout ends (no later outcomes);
- every ``predict_every`` steps a prediction of the current sub-goal: the sampled goal is the true
  one shifted by ``goal_offset_m`` along world x (so every keypoint's error is exactly
  ``goal_offset_m``); components: the sampled goal (weight 0.6), the true goal (0.3) and one
  10 cm off in z (0.1) — so the chosen component's error is ``goal_offset_m`` and the best one's 0;
  ``with_goals=False`` logs none (a method without π_hi: the oracle, DP);
- no ``/subgoals`` records unless ``with_subgoals`` (the real runner writes none: the catalog
  derives a rollout's sub-goals from its gripper command and its goal predictions).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ghost_logs.geometry import (
    keypoints_from_gripper_pose,
    make_transform,
    project_points,
    rotation_6d_from_matrix,
)
from ghost_logs.log.records import (
    CameraSpec,
    EpisodeInfo,
    EpisodeOutcome,
    GoalPrediction,
    StepOutcome,
    SubGoal,
)
from ghost_logs.log.writer import EpisodeWriter
from ghost_logs.testing.episodes import OPEN_M, default_cameras, synthetic_trajectory

LABELS = ("grasp", "release", "final")
WEIGHTS = (0.6, 0.3, 0.1)
R_DOWN = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])  # gripper approaching straight down


@dataclass
class RolloutSpec:
    """What one synthetic rollout holds (see the module docstring for the rules)."""

    policy: str = "policy"  # the method label a rollout is logged under
    checkpoint: str = "run-a/step_100"
    task: str = "mug-in-bin"
    seed: int = 0
    steps_completed: int = 2
    steps_total: int = 2
    goal_offset_m: float = 0.01
    failure_reason: str = "object not in target"
    num_steps: int = 24
    predict_every: int = 4
    with_depth: bool = True
    with_subgoals: bool = False
    with_goals: bool = True
    wrist_camera: bool = False
    width: int = 32
    height: int = 24
    color_format: str = "png"  # png | jpeg
    extra: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 0 <= self.steps_completed <= self.steps_total <= 2:
            raise ValueError(f"steps_completed {self.steps_completed} / steps_total {self.steps_total}: "
                             "need 0 <= completed <= total <= 2")
        if self.num_steps < 8 or self.predict_every < 1:
            raise ValueError("a synthetic rollout needs num_steps >= 8 and predict_every >= 1")

    @property
    def success(self) -> bool:
        return self.steps_completed == self.steps_total

    def kstep_success(self, k: int) -> bool:
        """Expected k-step success (first k task steps all succeeded)."""
        return k <= self.steps_completed


def wrist_camera(width: int, height: int) -> CameraSpec:
    """A camera on the gripper, 5 cm behind the grasp point, looking along the approach (ee x)."""
    f = 0.8 * width
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    R_ee_optical = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])  # optical z = ee x, optical x = ee y
    return CameraSpec("wrist", K, width, height, parent_frame="ee", has_depth=False, color_format="png",
                      T_parent_optical=make_transform(R_ee_optical, np.array([-0.05, 0.0, 0.0])))


def _cameras(spec: RolloutSpec) -> list[CameraSpec]:
    cams = default_cameras(spec.width, spec.height)
    for c in cams:
        c.has_depth = spec.with_depth
        c.color_format = spec.color_format
    return cams + ([wrist_camera(spec.width, spec.height)] if spec.wrist_camera else [])


def write_synthetic_rollout(path: str | Path, spec: RolloutSpec | None = None, *, overwrite: bool = False) -> Path:
    """Write one rollout episode following ``spec``; returns its path."""
    spec = spec or RolloutSpec()
    rng = np.random.default_rng(spec.seed)
    pos, opening, transitions = synthetic_trajectory(spec.num_steps, rng)
    n = spec.num_steps
    subgoal_steps = [min(s, n - 1) for s in transitions]  # grasp, release: the two task steps
    fail_index = spec.steps_completed if spec.steps_completed < spec.steps_total else None
    last = n if fail_index is None else subgoal_steps[fail_index] + 1  # a failed rollout ends at its failure
    cams = _cameras(spec)
    texture = {c.name: rng.integers(40, 200, (c.height, c.width, 3), dtype=np.uint8) for c in cams}
    info = EpisodeInfo(kind="rollout", embodiment="aloha-right", task=spec.task, instruction=f"do {spec.task}",
                       objects=["red_mug"], variant="red_mug", source="sim", fps=15.0, seed=spec.seed,
                       operator="", policy=spec.policy, checkpoint=spec.checkpoint, extra=dict(spec.extra))
    kps = [keypoints_from_gripper_pose(make_transform(R_DOWN, pos[k]), opening[k]) for k in range(n)]
    with EpisodeWriter(path, info, cameras=cams, overwrite=overwrite, small_chunk_steps=8) as w:
        for k in range(last):
            T = make_transform(R_DOWN, pos[k])
            color, depth = {}, {}
            for c in cams:
                img = texture[c.name].copy()
                uv, _ = project_points(kps[k], c.K, c.pose_at(T))
                for u, v in uv:
                    if np.isfinite(u) and np.isfinite(v) and 0 <= int(v) < c.height and 0 <= int(u) < c.width:
                        img[int(v), int(u)] = (255, 0, 0)
                color[c.name] = img
                if c.has_depth:
                    depth[c.name] = np.full((c.height, c.width), 600 + 5 * k, np.uint16)
            action = np.concatenate([pos[min(k + 1, n - 1)], rotation_6d_from_matrix(R_DOWN), [opening[k]]])
            # closed = the commanded state, as the simulator logs it (the fingers stop at the object's width)
            w.write_step(keypoints=kps[k], gripper_opening_m=float(opening[k]), gripper_closed=bool(opening[k] < OPEN_M),
                         color=color, depth_mm=depth, action=action, ee_pose=T)
            current = next((i for i, s in enumerate(subgoal_steps) if s >= k), len(subgoal_steps) - 1)
            if spec.with_goals and k % spec.predict_every == 0:
                w.write_goal_prediction(_prediction(k, current, kps[subgoal_steps[current]], spec))
            if k in subgoal_steps:
                i = subgoal_steps.index(k)
                ok = fail_index is None or i < fail_index
                w.write_outcome(StepOutcome(subgoal_index=i, label=LABELS[i], step=k, success=ok,
                                            failure_reason="" if ok else spec.failure_reason))
        if spec.with_subgoals:
            for i, s in enumerate(subgoal_steps):
                if s < last:
                    w.write_subgoal(SubGoal(index=i, step=s, label=LABELS[i], keypoints=kps[s]))
        w.finish(EpisodeOutcome(success=spec.success, steps_completed=spec.steps_completed,
                                steps_total=spec.steps_total, score=spec.steps_completed / spec.steps_total,
                                failure_reason="" if spec.success else spec.failure_reason))
    return Path(path)


def _prediction(step: int, index: int, target: np.ndarray, spec: RolloutSpec) -> GoalPrediction:
    sampled = target + np.array([spec.goal_offset_m, 0.0, 0.0])
    means = np.stack([sampled, target, target + np.array([0.0, 0.0, 0.1])])
    return GoalPrediction(step=step, subgoal_index=index, weights=np.array(WEIGHTS), means=means, sampled=sampled,
                          target=target, sigma_m=0.02, nll=1.0, policy=spec.policy)


def default_rollout_specs(good: str, bad: str, seeds: int = 3) -> list[RolloutSpec]:
    """A small evaluation: two methods (labels ``good`` and ``bad``) on two tasks, ``seeds`` trials
    each, with varied outcomes.

    ``good`` completes both steps except on its last seed (fails step 2); ``bad`` fails step 1 on
    seed 0, step 2 on the others. ``good``'s goals are 1 cm off, ``bad``'s 8 cm (bad goals)."""
    specs = []
    for task in ("mug-in-bin", "plate-on-table"):
        for s in range(seeds):
            specs.append(RolloutSpec(policy=good, checkpoint=f"run-{good}/step_200", task=task, seed=100 + s,
                                     steps_completed=2 if s < seeds - 1 else 1, goal_offset_m=0.01,
                                     failure_reason="mug dropped"))
            specs.append(RolloutSpec(policy=bad, checkpoint=f"run-{bad}/step_200", task=task, seed=200 + s,
                                     steps_completed=0 if s == 0 else 1, goal_offset_m=0.08,
                                     failure_reason="missed grasp" if s == 0 else "object not in target"))
    return specs


def write_rollouts(folder: str | Path, specs: Iterable[RolloutSpec]) -> list[Path]:
    """Write one file per spec into ``folder`` (``rollout-<policy>-<task>-<seed>.mcap``)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return [write_synthetic_rollout(folder / f"rollout-{s.policy}-{s.task}-{s.seed}.mcap", s) for s in specs]
