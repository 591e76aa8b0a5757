"""Copy an episode into a new file, optionally a step range of it and with added per-step streams.

The one way the platform derives an episode from another (``ghost doctor --fix trim``'s idle
trim, ``ghost relabel``'s expert labels): never in place, the copy has its own file and the info
the caller gives (its own episode id). Steps keep their log times; sub-goals, outcomes and goal
predictions inside the range are kept with their steps renumbered. Colour images are decoded and
re-encoded in the camera's format (PNG is lossless; JPEG loses a little, like any re-encoding).
A refused copy leaves no file.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ghost_logs.errors import GhostError
from ghost_logs.log import messages as m
from ghost_logs.log.reader import EpisodeReader
from ghost_logs.log.records import CameraSpec, EpisodeInfo, EpisodeOutcome, SubGoal
from ghost_logs.log.writer import EpisodeWriter


def cameras_as_written(reader: EpisodeReader) -> list[CameraSpec]:
    """The cameras with the colour format their first image was written in (PNG stays lossless)."""
    cams = []
    for cam in reader.cameras.values():
        first = next(iter(reader.messages([m.color_topic(cam.name)])), None)
        fmt = first[2].format if first is not None and first[2].format in ("jpeg", "png") else cam.color_format
        cams.append(dataclasses.replace(cam, color_format=fmt))
    return cams


def _per_step(a: np.ndarray | None, n: int, shape: tuple[int, ...], what: str, path: Path) -> np.ndarray | None:
    if a is None:
        return None
    a = np.asarray(a)
    if a.shape != (n, *shape):
        raise GhostError(f"{path}: {what} must have shape {(n, *shape)} (one per step), got {a.shape}")
    return a


def copy_episode(reader: EpisodeReader, out: Path, info: EpisodeInfo, *, first: int = 0, last: int | None = None,
                 expert_action: np.ndarray | None = None, intervention: np.ndarray | None = None,
                 subgoals: list[SubGoal] | None = None, outcome: EpisodeOutcome | None = None) -> Path:
    """Steps ``first``..``last`` (inclusive; default all) of ``reader``'s episode as a new episode at
    ``out`` with ``info``. ``expert_action`` (N, 10) (NaN rows: none at that step) replaces the
    ``/action/expert`` stream and ``intervention`` (N,) bool the ``/intervention`` flags, N being the
    copied steps; ``subgoals`` replace the source's; ``outcome`` defaults to the source's."""
    last = reader.num_steps - 1 if last is None else last
    if not 0 <= first <= last < reader.num_steps:
        raise GhostError(f"{reader.path}: step range {first}..{last} is outside its {reader.num_steps} steps")
    if out.exists():
        raise GhostError(f"{out} exists; move it away first (a copy never overwrites)")
    n = last - first + 1
    labels = _per_step(expert_action, n, (10,), "expert_action", reader.path)
    flags = _per_step(intervention, n, (), "intervention", reader.path)
    rec = reader.record
    w = EpisodeWriter(out, info, cameras=cameras_as_written(reader), start_time_ns=int(reader.step_times_ns[first]),
                      recorded_at=rec.recorded_at or None)
    with w:
        try:
            for step in reader.iter_steps(first, last + 1):
                k = step.index - first
                label = step.expert_action if labels is None else labels[k]
                w.write_step(
                    keypoints=step.keypoints, gripper_opening_m=step.gripper_opening_m,
                    gripper_closed=step.gripper_closed, keypoint_source=step.keypoint_source,
                    keypoint_confidence=step.keypoint_confidence, color=step.color, depth_mm=step.depth_mm,
                    joints=step.joints, action=step.action, ee_pose=step.ee_pose, log_time_ns=step.log_time_ns,
                    expert_action=None if label is None or not np.all(np.isfinite(label)) else label,
                    intervention=step.intervention if flags is None else bool(flags[k]))
            _copy_events(reader, w, first, last, subgoals)
            w.finish(rec.outcome if outcome is None else outcome)
        except BaseException:
            w.discard()  # bad input leaves no half-written copy
            raise
    return out


def _copy_events(reader: EpisodeReader, w: EpisodeWriter, first: int, last: int, subgoals: list[SubGoal] | None) -> None:
    if subgoals is None:
        kept = [sg for sg in reader.subgoals() if first <= sg.step <= last]
        subgoals = [dataclasses.replace(sg, index=i, step=sg.step - first, log_time_ns=None) for i, sg in enumerate(kept)]
    for sg in subgoals:
        w.write_subgoal(sg)
    for o in reader.outcomes():
        if first <= o.step <= last:
            w.write_outcome(dataclasses.replace(o, step=o.step - first, log_time_ns=None))
    for g in reader.goal_predictions():
        if first <= g.step <= last:
            w.write_goal_prediction(dataclasses.replace(g, step=g.step - first, log_time_ns=None))
