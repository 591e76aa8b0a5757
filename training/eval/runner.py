"""One rollout, and an evaluation as a process pool of rollouts.

:func:`run_rollout` is a plain function of a :class:`RolloutJob` (method, task, eval seed, runs,
config, output path) — so a process pool maps it today and Ray could later. It drives
``sim.env.SimEnv`` and logs every step through ``sim.logging.write_observation`` into an
``EpisodeWriter`` (kind ``rollout``): images, keypoints, actions, every goal prediction with the
true next sub-goal, each task step's outcome as it happens, and the final outcome with a failure
reason. A crash (policy exception, NaN action, simulator instability) ends the rollout as a
failed episode with that reason; the evaluation goes on.

The episode is written to ``<path>.partial`` and renamed when closed, so a file at ``path`` is a
finished rollout: an interrupted evaluation resumes by skipping them (:func:`evaluate`).
"""

from __future__ import annotations

import os
import uuid
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ghost_logs.log.records import EpisodeOutcome, StepOutcome
from training.eval.config import RolloutConfig
from training.live.policy import Decision, GoalTracker, Policy

ROLLOUT_NAMESPACE = uuid.UUID("0f7d2a61-8f7c-4b83-9a57-3c2b8e61d0a4")
ACTION_DIM = 10


@dataclass(frozen=True)
class RolloutJob:
    method: str
    task: str
    seed: int                  # the episode (eval) seed
    trial: int
    path: str                  # the finished episode file
    label: str = ""
    tag: str = ""              # names the (method, checkpoints, config) this rollout belongs to
    runs: dict[str, str] = field(default_factory=dict)
    workspace: str = ""
    cfg: RolloutConfig = field(default_factory=RolloutConfig)


@dataclass(frozen=True)
class RolloutResult:
    path: str
    task: str
    seed: int
    success: bool
    steps_completed: int
    steps_total: int
    num_steps: int
    failure_reason: str
    timings: dict[str, str] = field(default_factory=dict)  # the episode record's extra.*_ms_* fields


def classify_failure(statuses: list[StepOutcome], achieved: dict[int, int], gripper_closed: bool,
                     timed_out: bool) -> str:
    """The failure category of a rollout that did not complete every task step, from the sim's
    checks: ``no grasp`` | ``dropped`` | ``missed target`` | ``knocked over`` | ``timeout``.

    ``achieved`` maps task-step index -> step it first succeeded. A place that failed while the
    gripper is still closed lost the object in transit (dropped) unless it is simply still held
    (timeout: it ran out of time carrying it).
    """
    first = next((s for s in statuses if s.subgoal_index not in achieved), None)
    if first is None:
        return "timeout"
    if first.label == "grasp" or first.subgoal_index == 0:
        return "knocked over" if "fell off" in first.failure_reason else "no grasp"
    why = first.failure_reason.lower()
    if "fell off" in why:  # off the table: lost in transit while held, else pushed
        return "dropped" if gripper_closed else "knocked over"
    if "tipped" in why:
        return "knocked over"
    if "still held" in why or "still moving" in why:
        return "timeout"
    if gripper_closed:  # not held, yet the jaw never opened: it fell out
        return "dropped"
    if "not over" in why or "surface" in why:
        return "missed target"
    return "timeout" if timed_out else "missed target"


def rollout_id(job: RolloutJob) -> str:
    """The rollout's episode id: method, evaluation tag, task, seed — and the label when it is not the
    method's name, so two evaluations of one checkpoint under different labels (e.g. before and after a
    change to how it is loaded) are two sets of episodes, not duplicates of each other."""
    label = f"/{job.label}" if job.label and job.label != job.method else ""
    return str(uuid.uuid5(ROLLOUT_NAMESPACE, f"{job.method}/{job.tag}/{job.task}/{job.seed}{label}"))


def _rollout_info(env_info: Any, job: RolloutJob, policy: Policy) -> Any:
    return replace(
        env_info, kind="rollout", policy=job.method, checkpoint=policy.checkpoint, seed=job.seed,
        operator="", episode_id=rollout_id(job),
        extra={**dict(env_info.extra), "label": job.label or job.method, "eval_tag": job.tag, "trial": str(job.trial),
               **{f"run_{k}": v for k, v in sorted(job.runs.items())},
               **({"goal_noise_m": f"{job.cfg.goal_noise_m:g}"} if job.cfg.goal_noise_m else {})},
    )


def _bad_action(a: np.ndarray) -> str:
    if a.shape != (ACTION_DIM,):
        return f"action of shape {a.shape}, expected ({ACTION_DIM},)"
    if not np.all(np.isfinite(a)):
        return "non-finite action (NaN or inf)"
    return ""


def run_rollout(job: RolloutJob, *, env: Any = None, policy: Policy | None = None) -> RolloutResult:
    """Run and log one rollout. ``env`` / ``policy`` default to ``SimEnv`` and the job's method."""
    from ghost_logs.log.writer import EpisodeWriter
    from sim.logging import write_observation
    from sim.oracle import true_subgoals

    final = Path(job.path)
    partial = final.with_name(final.name + ".partial")
    partial.unlink(missing_ok=True)  # a rollout killed earlier: start it again
    final.parent.mkdir(parents=True, exist_ok=True)
    if env is None:
        env = make_env(job)
    if policy is None:
        from training.eval.learned import build_policy

        policy = build_policy(job.method, job.runs, job.workspace, job.cfg)
    with env:
        obs = env.reset()
        policy.reset(env, obs)
        # The true sub-goals cost a replay of the expert: only for methods that predict or follow goals.
        tracker = GoalTracker(true_subgoals(env) if policy.uses_goals else [], job.cfg.subgoal_tol_m)
        info = _rollout_info(env.info, job, policy)
        with EpisodeWriter(partial, info, cameras=list(env.camera_specs()), start_time_ns=int(obs.time_ns)) as w:
            outcome, num_steps = _loop(job, env, policy, tracker, obs, w, write_observation)
            timings = policy.timings.as_extra(num_steps)
            w.finish(outcome, extra=timings)
        os.replace(partial, final)
    return RolloutResult(str(final), job.task, job.seed, bool(outcome.success), outcome.steps_completed,
                         outcome.steps_total, num_steps, outcome.failure_reason, timings)


def _loop(job: RolloutJob, env: Any, policy: Policy, tracker: GoalTracker, obs: Any, w: Any,
          write_observation: Any) -> tuple[EpisodeOutcome, int]:
    """The step loop; returns the outcome and the number of executed steps."""
    from sim.oracle import target_state

    achieved: dict[int, int] = {}      # task step -> first step it succeeded
    pending: list[StepOutcome] = []    # outcomes decided at the step about to be written
    statuses: list[StepOutcome] = list(env.step_status())
    crash = ""
    t = 0
    unstable0 = _instabilities(env)
    for t in range(job.cfg.max_steps):  # noqa: B007 - t is the number of executed steps after the loop
        tracker.update(obs, statuses, target_state(env, statuses) if tracker.follows_state else None)
        try:
            d: Decision = policy.act(obs, tracker)
            a = np.asarray(d.action, dtype=np.float64).reshape(-1) if d.action is not None else np.full(1, np.nan)
            bad = _bad_action(a)
        except Exception as exc:  # noqa: BLE001 - any policy crash is a failed rollout, not a failed eval
            d, a, bad = Decision(np.zeros(ACTION_DIM)), None, f"{type(exc).__name__}: {exc}"
        if bad:
            write_observation(w, obs, action=None, source="fk")
            _flush(w, pending)
            crash = f"policy error: {bad}"
            break
        write_observation(w, obs, action=a, source="fk")
        _flush(w, pending)
        if d.goal is not None:
            sg = tracker.current
            w.write_goal_prediction(replace(d.goal, step=t, subgoal_index=tracker.index,
                                            target=None if sg is None else sg.keypoints, policy=policy.name))
        try:
            obs = env.step(a)
            statuses = list(env.step_status())
            bad_obs = not np.all(np.isfinite(np.asarray(obs.keypoints, dtype=np.float64)))
        except Exception as exc:  # noqa: BLE001 - MuJoCo instability and the like
            crash, bad_obs = f"sim instability: {type(exc).__name__}: {exc}", False
        if bad_obs:
            crash = "sim instability: non-finite keypoints after the step"
        elif not crash and _instabilities(env) > unstable0:
            crash = "sim instability: MuJoCo reset the simulation (NaN/Inf accelerations)"
        if crash:
            t += 1
            break
        for s in statuses:
            if s.success and s.subgoal_index not in achieved:
                achieved[s.subgoal_index] = t + 1
                pending.append(StepOutcome(s.subgoal_index, s.label, t + 1, True, ""))
        if env.done:
            t += 1
            break
    else:
        t = job.cfg.max_steps
    if not crash:
        write_observation(w, obs, action=None, source="fk")  # the state the outcome is judged on
        _flush(w, pending)
    return _finish(w, statuses, achieved, obs, crash, timed_out=t >= job.cfg.max_steps), t


def _instabilities(env: Any) -> int:
    """How often MuJoCo flagged bad accelerations so far (it then resets the state and carries
    on, so the scene after it is not the one the policy acted in)."""
    data = getattr(getattr(env, "scene", None), "data", None)
    if data is None or not hasattr(data, "warning"):
        return 0
    import mujoco

    return int(data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number)


def _flush(w: Any, pending: list[StepOutcome]) -> None:
    for o in pending:
        w.write_outcome(o)
    pending.clear()


def _finish(w: Any, statuses: list[StepOutcome], achieved: dict[int, int], obs: Any, crash: str,
            timed_out: bool) -> EpisodeOutcome:
    """Write the failed steps' outcomes at the last step and build the episode outcome.

    A task step counts once the sim's check passed (a grasp is followed by a release); the
    rollout stops when the sim reports every step done, so the last step is judged as it ends.
    """
    last = w.num_steps - 1
    total = len(statuses)
    done = 0
    for s in sorted(statuses, key=lambda s: s.subgoal_index):
        if s.subgoal_index not in achieved:
            break
        done += 1
    for s in statuses:
        if s.subgoal_index not in achieved:
            reason = crash or s.failure_reason or "not achieved"
            w.write_outcome(StepOutcome(s.subgoal_index, s.label, last, False, reason))
    success = done == total and total > 0 and not crash
    if success:
        reason = ""
    elif crash:
        reason = crash
    else:
        cat = classify_failure(statuses, achieved, bool(getattr(obs, "gripper_closed", False)), timed_out)
        first = next((s for s in statuses if s.subgoal_index not in achieved), None)
        detail = f"{first.label}: {first.failure_reason}" if first is not None and first.failure_reason else ""
        reason = f"{cat}: {detail}" if detail else cat
    return EpisodeOutcome(success=success, steps_completed=done, steps_total=total,
                          score=done / total if total else 0.0, failure_reason=reason)


def make_env(job: RolloutJob) -> Any:
    from sim.config import EpisodeConfig
    from sim.env import SimEnv
    from sim.model import SceneConfig

    cfg = EpisodeConfig(scene=SceneConfig(width=job.cfg.width, height=job.cfg.height), max_steps=job.cfg.max_steps)
    return SimEnv(task=job.task, seed=job.seed, embodiment="robot", cfg=cfg)
