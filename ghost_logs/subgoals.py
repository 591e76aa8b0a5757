"""Sub-goal extraction at gripper close/open transitions (paper, "Data Collection").

Pure numpy: used on simulated teleop data and on real data alike. Feed it the gripper signal that
says what the operator *meant* — on ALOHA the leader's gripper command (``action[:, 9]``) — rather
than the measured finger gap, which stops at the object's width when the jaw closes on it.
"""

from __future__ import annotations

import numpy as np

from ghost_logs.errors import GhostError
from ghost_logs.log.records import SubGoal

DEFAULT_CLOSE_BELOW_M = 0.010
DEFAULT_OPEN_ABOVE_M = 0.015
DEFAULT_MIN_HOLD_STEPS = 2

# What a gripper event means as a sub-goal.
EVENT_LABELS = {"close": "grasp", "open": "release"}


def gripper_transitions(
    gripper_opening_m: np.ndarray,
    close_below_m: float = DEFAULT_CLOSE_BELOW_M,
    open_above_m: float = DEFAULT_OPEN_ABOVE_M,
    min_hold_steps: int = DEFAULT_MIN_HOLD_STEPS,
) -> list[tuple[int, str]]:
    """``[(step, "close" | "open"), ...]`` of a gripper opening signal ``(T,)`` in metres.

    Hysteresis: the gripper counts as closing when the opening drops below ``close_below_m`` and
    as opening when it rises above ``open_above_m``; a change counts only if the new state lasts
    ``min_hold_steps`` steps (or until the end), so a twitch of the trigger is not a sub-goal.
    The state at step 0 is closed when the opening starts below ``close_below_m``, else open.
    """
    g = np.asarray(gripper_opening_m, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(g)):
        raise GhostError("gripper_opening_m contains NaN or inf; fill or drop those steps first")
    if not close_below_m < open_above_m:
        raise GhostError(
            f"hysteresis needs close_below_m < open_above_m, got {close_below_m} and {open_above_m}"
        )
    if min_hold_steps < 1:
        raise GhostError(f"min_hold_steps must be >= 1, got {min_hold_steps}")
    closed = bool(len(g) and g[0] < close_below_m)
    out: list[tuple[int, str]] = []
    t = 1
    while t < len(g):
        if not closed and g[t] < close_below_m:
            window = g[t : t + min_hold_steps]
            if np.all(window < open_above_m):  # stays closed (not re-opened) long enough
                out.append((t, "close"))
                closed = True
        elif closed and g[t] > open_above_m:
            window = g[t : t + min_hold_steps]
            if np.all(window > close_below_m):
                out.append((t, "open"))
                closed = False
        t += 1
    return out


def extract_subgoals(
    gripper_opening_m: np.ndarray,
    keypoints: np.ndarray,
    close_below_m: float = DEFAULT_CLOSE_BELOW_M,
    open_above_m: float = DEFAULT_OPEN_ABOVE_M,
    min_hold_steps: int = DEFAULT_MIN_HOLD_STEPS,
) -> list[SubGoal]:
    """Sub-goals of an episode: the end-effector keypoints at every gripper close ("grasp") and
    open ("release") transition, and at the final frame ("final").

    ``gripper_opening_m`` (T,) metres; ``keypoints`` (T, 4, 3) world metres. Returns
    :class:`~ghost_logs.log.records.SubGoal` with ``source="gripper"``, indexed in time order.
    """
    g = np.asarray(gripper_opening_m, dtype=np.float64).reshape(-1)
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[1:] != (4, 3):
        raise GhostError(f"keypoints must have shape (T, 4, 3), got {kp.shape}")
    if len(g) != len(kp):
        raise GhostError(f"gripper_opening_m has {len(g)} steps but keypoints has {len(kp)}")
    if len(g) == 0:
        return []
    return subgoals_from_events(gripper_transitions(g, close_below_m, open_above_m, min_hold_steps), kp, "gripper")


def subgoals_from_events(events: list[tuple[int, str]], keypoints: np.ndarray, source: str) -> list[SubGoal]:
    """Sub-goals from gripper events ``[(step, "close" | "open"), ...]`` in time order, however they
    were found (:func:`gripper_transitions`, a simulated human's script, an annotator).

    A close is a "grasp", an open a "release", and the last frame is a "final" sub-goal unless an
    event already falls on it. ``keypoints`` (T, 4, 3) world metres; ``source`` is the
    :class:`~ghost_logs.log.records.SubGoal` source (``"gripper"``, ``"annotation"``). No steps, no
    sub-goals.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[1:] != (4, 3):
        raise GhostError(f"keypoints must have shape (T, 4, 3), got {kp.shape}")
    T = len(kp)
    if T == 0:
        return []
    steps: list[tuple[int, str]] = []
    for t, e in events:
        if e not in EVENT_LABELS:
            raise GhostError(f"gripper event {e!r} at step {t} is not one of {', '.join(EVENT_LABELS)}")
        if not 0 <= t < T:
            raise GhostError(f"gripper event {e!r} at step {t} is outside the episode's {T} steps")
        steps.append((int(t), EVENT_LABELS[e]))
    if not steps or steps[-1][0] != T - 1:
        steps.append((T - 1, "final"))
    return [SubGoal(index=i, step=t, label=lab, keypoints=kp[t], source=source) for i, (t, lab) in enumerate(steps)]
