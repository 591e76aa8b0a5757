"""``ghost relabel``: DAgger's labels for sim rollouts — what the expert would have done at every
state the policy reached.

For each rollout (kind ``rollout``, source ``sim``, its task / seed / variant in the record) the
sim episode is rebuilt as the runner built it (:func:`rollout_env`), the logged executed actions
are replayed step by step, and at each step a fresh ``env.expert()`` — created at that state — is
asked for its action: the label, written as ``/action/expert``. Replay fidelity is checked, not
assumed: the replayed keypoints must match the logged ones within ``tol_m`` at every step, else
the episode is refused in one line (the sim build or its settings differ from the recording's).

The labelled copy is a NEW episode (never an edit in place, :func:`ghost_logs.log.copy.copy_episode`):
``episodes/relabelled/<rollout folder>/<name>`` with the source's streams, kind ``rollout``,
``extra.relabelled_from`` = the source's episode id, its ``/intervention`` flags all False (a
relabelled step is no human takeover), and as its sub-goals the expert's next sub-goal *at each
state* (:func:`expert_subgoals`): the place while the target is held, the withdrawal once it is
placed, else the grasp of the expert's demonstration of the same seed and layout
(``sim.oracle.true_subgoals``) moved with the target wherever the rollout pushed it. So the
sub-goal after step t is what the expert would do next from there — after a close on air, grasp
again — the label π_hi learns from (DAgger for π_hi) and the goal π_lo's label action heads for.
A split of these trains π_hi on those sub-goals and π_lo / DP on the expert's actions
(``training.data``: a label stream wins over the executed action).
"""

from __future__ import annotations

import dataclasses
import os
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ghost_logs import storage
from ghost_logs.errors import GhostError, TrainingError
from ghost_logs.log.records import EpisodeInfo, SubGoal
from ghost_logs.workspace import Workspace, find_episode_urls

RELABEL_NAMESPACE = uuid.UUID("3c9f5e2a-7b41-4d0e-8a6c-2f9e1b7d5a10")
REPLAY_TOL_M = 1e-4    # replayed vs logged keypoints: the same physics reproduces them to float precision


@dataclass(frozen=True)
class RelabelResult:
    source: Path | str           # a URL in a remote workspace, as is the copy
    path: Path | str | None      # the labelled copy (None: refused)
    steps: int = 0
    replay_error_m: float = 0.0  # largest keypoint distance replayed vs logged
    refused: str = ""            # why not, one line
    existed: bool = False        # the copy was there from an earlier run

    def line(self) -> str:
        if self.refused:
            return f"refused {self.source}: {self.refused}"
        how = "already relabelled" if self.existed else f"relabelled {self.steps} steps, replay error {self.replay_error_m:.1e} m"
        return f"{self.source} -> {self.path} ({how})"


def relabelled_path(workspace: str | os.PathLike[str] | Workspace, source: storage.Location) -> storage.Location:
    """``episodes/relabelled/<the rollout's folder>/<its name>``: a URL in a remote workspace."""
    ws = Workspace.of(workspace)
    folder = source.parent.name if isinstance(source, Path) else source.rsplit("/", 2)[-2]
    return storage.join(ws.episodes_location, "relabelled", folder, storage.name_of(source))


def rollout_env(info: EpisodeInfo, width: int, height: int) -> Any:
    """The rollout's sim episode as ``training.eval.runner.make_env`` built it, without rendering
    (the replay needs physics only; the images are copied from the file)."""
    from sim.config import EpisodeConfig
    from sim.env import SimEnv
    from sim.model import SceneConfig

    scene = SceneConfig(width=width, height=height, control_hz=float(info.fps), render=False)
    cfg = EpisodeConfig(scene=scene, layout=info.extra.get("layout", "default"))
    return SimEnv(task=info.task, seed=int(info.seed), embodiment="robot", cfg=cfg, variant=info.variant or None,
                  render=False)


def _refusal(info: EpisodeInfo, actions: np.ndarray | None) -> str:
    """Why an episode cannot be relabelled ('' when it can)."""
    if info.kind != "rollout" or info.source != "sim":
        return f"it is a {info.source or '?'} {info.kind or '?'} episode; only sim rollouts can be replayed"
    if info.seed is None or not info.task:
        return "its record has no seed or task to rebuild the sim episode from"
    if info.embodiment.startswith("human"):
        return "a human-hand episode has no robot actions to replay"
    if actions is None or len(actions) < 2 or not np.isfinite(actions[:-1]).all():
        return "it lacks an executed /action on a step before its last; it cannot be replayed"
    if info.extra.get("relabelled_from"):
        return "it is itself a relabelled copy; relabel its source"
    return ""


def _replay(env: Any, actions: np.ndarray, logged_kp: np.ndarray, tol_m: float
            ) -> tuple[np.ndarray, list[Any], list[SubGoal], float, str]:
    """Replay ``actions`` (N, 10) in ``env``: (labels (N, 10), the target's state at each step (N,
    ``sim.oracle.TargetState``), the expert's demonstrated sub-goals, the largest replay error m,
    the refusal or '')."""
    from sim.oracle import target_state, true_subgoals

    n = len(actions)
    labels, states = np.full((n, 10), np.nan), []
    with env:
        obs = env.reset()
        demo, worst = true_subgoals(env), 0.0
        for k in range(n):
            err = float(np.max(np.linalg.norm(np.asarray(obs.keypoints, dtype=np.float64) - logged_kp[k], axis=1)))
            worst = max(worst, err)
            if not err <= tol_m:
                return labels, states, [], worst, (f"replayed keypoints differ from the logged ones by {err:.2e} m at step {k} "
                                                   f"(tolerance {tol_m:.0e} m): the sim build or settings differ from the recording's")
            states.append(target_state(env))
            labels[k] = np.asarray(env.expert().act(obs), dtype=np.float64)  # a fresh expert, at this state
            if k < n - 1:
                obs = env.step(actions[k])
    return labels, states, demo, worst, ""


REGRASP_MOVE_M = 0.01  # a pushed target's grasp is a new sub-goal once it has moved this far from the last one


def expert_subgoals(demo: list[SubGoal], states: list[Any]) -> list[SubGoal]:
    """The expert's next sub-goal at every replayed state (``sim.oracle.PickPlaceGoals.next_from``:
    the place while held, the withdrawal once placed, else the grasp moved with the target), as
    sub-goal events: the next event after step t holds what the expert would do next from step t.

    A run of steps with one label becomes one event, placed on the step after the run (the last
    step for the final run); a moving grasp starts a new event each ``REGRASP_MOVE_M``. Steps
    where the target is tipped over take the label of the steps after them (it may land upright
    and be grasped again); from the last labelled step on, nothing (it stayed down). A
    demonstration that is not grasp ... release, final gives no events."""
    from sim.oracle import PickPlaceGoals

    goals = PickPlaceGoals.of(demo)
    if goals is None or not states:
        return []
    labelled = [(k, nxt) for k, s in enumerate(states) if (nxt := goals.next_from(s, states[0])) is not None]
    n, out, first = len(states), [], 0
    for j in range(1, len(labelled) + 1):
        _, (i0, kp0) = labelled[first]
        ends = j == len(labelled) or labelled[j][1][0] != i0 or (
            float(np.max(np.linalg.norm(labelled[j][1][1] - kp0, axis=1))) > REGRASP_MOVE_M)
        if not ends:
            continue
        k_last, (i, kp) = labelled[j - 1]
        step = min(k_last + 1, n - 1)
        if out and step <= out[-1].step:  # a one-step run at the very end: nothing left to label
            break
        out.append(dataclasses.replace(goals.demo[i], index=len(out), step=step, keypoints=kp.copy(), source="gripper",
                                       log_time_ns=None))
        first = j
    return out


def relabel_episode(source: str | os.PathLike[str], workspace: str | os.PathLike[str],
                    tol_m: float = REPLAY_TOL_M) -> RelabelResult:
    """Relabel one rollout into its copy (:func:`relabelled_path`); a refusal is a result, not an error."""
    from ghost_logs.log.copy import copy_episode
    from ghost_logs.log.reader import EpisodeReader

    src = storage.location(source)
    out = relabelled_path(workspace, src)
    if storage.stat(out) is not None:
        return RelabelResult(src, out, existed=True)
    with EpisodeReader(src) as r:
        info, traj = r.record.info, r.trajectory()
        why = _refusal(info, traj["action"])
        if why:
            return RelabelResult(src, None, refused=why)
        cam = next(iter(r.cameras.values()), None)
        try:
            env = rollout_env(info, cam.width if cam else 160, cam.height if cam else 120)
        except GhostError as exc:
            return RelabelResult(src, None, refused=f"its sim episode cannot be rebuilt: {exc}")
        labels, states, demo, err, why = _replay(env, traj["action"], traj["keypoints"], tol_m)
        if why:
            return RelabelResult(src, None, replay_error_m=err, refused=why)
        new = dataclasses.replace(info, episode_id=str(uuid.uuid5(RELABEL_NAMESPACE, info.episode_id)),
                                  extra={**info.extra, "relabelled_from": info.episode_id})
        local = out if isinstance(out, Path) else Workspace.of(workspace).root / "relabelled" / storage.name_of(out)
        local.parent.mkdir(parents=True, exist_ok=True)
        copy_episode(r, local, new, expert_action=labels, intervention=np.zeros(len(labels), dtype=bool),
                     subgoals=expert_subgoals(demo, states))
    if isinstance(out, str):  # written in the cache folder, uploaded whole, the local copy dropped
        storage.publish(local, out)
        local.unlink()
    return RelabelResult(src, out, steps=len(labels), replay_error_m=err)


def relabel(episodes: list[str], workspace: str | os.PathLike[str], tol_m: float = REPLAY_TOL_M, *,
            index: bool = True) -> list[RelabelResult]:
    """``ghost relabel`` as a function: every episode (files, or folders of ``.mcap`` files) relabelled
    or refused, then the workspace indexed. Arguments are checked before any work."""
    ws = Workspace.of(workspace)
    if not ws.remote and not ws.root.is_dir():
        raise TrainingError(f"-w {ws.root}: the workspace does not exist; pass the one holding the rollouts")
    if not (isinstance(tol_m, int | float) and 0 < tol_m < float("inf")):
        raise TrainingError(f"--tol-m {tol_m!r}: give a positive distance in metres")
    files: list[storage.Location] = []
    for e in episodes:
        p = storage.location(e)
        if isinstance(p, str):
            files += find_episode_urls(p)
        elif p.is_dir():
            files += sorted(p.rglob("*.mcap"))
        elif p.is_file():
            files.append(p)
        else:
            raise TrainingError(f"{p}: no such episode file or folder")
    if not files:
        raise TrainingError(f"no .mcap episode in {', '.join(episodes)}")
    results = [relabel_episode(f, ws, tol_m) for f in files]
    if index and any(r.path is not None and not r.existed for r in results):
        from ghost_logs.catalog.indexer import index_workspace

        index_workspace(ws)
    return results
