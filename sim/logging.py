"""One helper that writes a :class:`sim.observation.Observation` as an episode step, for every writer of
sim data (the demonstration recorder, the rollout runner): nothing is logged twice by hand."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ghost_logs.log.writer import EpisodeWriter
    from sim.observation import Observation


def write_observation(writer: EpisodeWriter, obs: Observation, *, action: np.ndarray | None = None,
                      source: str | None = None, expert_action: np.ndarray | None = None,
                      recovery: str = "") -> int:
    """Write ``obs`` (and the ``action`` taken from it, (10,)) as the next step, at the
    observation's simulation time; returns the step index.

    ``source``: the keypoints' source (``fk`` | ``tracker``), default the observation's own. A
    tracked hand logs its confidences and no pose, joints or action: a tracker measures points.
    ``expert_action`` (10,): the demonstrator's clean action when ``action`` carries DART noise;
    ``recovery``: the kind of recovery this step belongs to ("" none).
    """
    src = source or obs.keypoint_source
    tracked = src == "tracker"
    return writer.write_step(
        keypoints=obs.keypoints, keypoint_source=src,
        keypoint_confidence=obs.keypoint_confidence if tracked else None,
        gripper_opening_m=obs.gripper_opening_m, gripper_closed=obs.gripper_closed,
        color=obs.color, depth_mm=obs.depth_mm, joints=None if tracked else obs.joints,
        action=None if tracked else action, ee_pose=None if tracked else obs.ee_pose,
        log_time_ns=obs.time_ns, expert_action=None if tracked else expert_action, recovery=recovery,
    )
