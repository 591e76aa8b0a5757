"""Sub-goals the catalog derives for rollouts, whose files record none (the runner logs actions,
goal predictions and outcomes, not sub-goals).

- ``gripper``: the transitions of the recorded gripper state (``/ee/keypoints`` ``gripper_closed``,
  the recorder's own flag, whose threshold fits its gripper — the doctor reads the same), through
  the extractor's hysteresis (:func:`ghost_logs.subgoals.gripper_transitions`, so a one-step
  twitch is no transition) and :func:`~ghost_logs.subgoals.subgoals_from_events`: a grasp at each
  close, a release at each open, the last frame; origin ``trajectory``.
- ``true``: the simulator's true sub-goals the rollout was scored against, i.e. the ``target`` of
  its ``/policy/goal`` records, one per sub-goal index; its step is the first prediction aimed at a
  later index (the rollout reached it and moved on), else the last prediction aimed at it, with
  ``(not reached)`` in the label; origin ``goal_predictions``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ghost_logs.subgoals import gripper_transitions, subgoals_from_events


def _rel_s(t_ns: int, t0: int) -> float:
    return (int(t_ns) - t0) / 1e9


def trajectory_subgoal_rows(eid: str, traj: dict[str, np.ndarray | None], t0: int) -> list[dict[str, Any]]:
    """Gripper sub-goals of a trajectory (see the module docstring); none when a step has no keypoints."""
    t, kp = traj["log_time_ns"], traj["keypoints"]
    if len(t) == 0:
        return []
    closed = traj["gripper_closed"]
    if closed is None or not np.all(np.isfinite(kp)):
        return []
    state = np.where(np.asarray(closed, dtype=bool), 0.0, 1.0)  # 0/1 opening: closed below 0.5
    events = gripper_transitions(state, close_below_m=0.5, open_above_m=0.5 + 1e-9)
    return [{"episode_id": eid, "source": "gripper", "origin": "trajectory", "index": sg.index, "step": sg.step,
             "log_time_ns": int(t[sg.step]), "time_s": _rel_s(t[sg.step], t0), "label": sg.label,
             "keypoints_m": sg.keypoints.tolist()} for sg in subgoals_from_events(events, kp, "gripper")]


def true_subgoal_rows(eid: str, goals: list[Any], traj: dict[str, np.ndarray | None], t0: int) -> list[dict[str, Any]]:
    """The true sub-goals of a rollout's goal predictions (see the module docstring)."""
    t = traj["log_time_ns"]
    n = len(t)
    scored = sorted((g for g in goals if g.target is not None), key=lambda g: g.step)
    rows = []
    for index in sorted({g.subgoal_index for g in scored}):
        mine = [g for g in scored if g.subgoal_index == index]
        later = next((g.step for g in scored if g.subgoal_index > index), None)
        step = min(int(later if later is not None else mine[-1].step), max(n - 1, 0))
        label = f"true {index}" + ("" if later is not None else " (not reached)")
        t_ns = int(t[step]) if n else int(mine[-1].log_time_ns or t0)
        rows.append({"episode_id": eid, "source": "true", "origin": "goal_predictions", "index": index, "step": step,
                     "log_time_ns": t_ns, "time_s": _rel_s(t_ns, t0), "label": label,
                     "keypoints_m": np.asarray(mine[0].target, dtype=np.float64).tolist()})
    return rows
