"""Record one demonstration (robot teleop expert or simulated human) by driving a
:class:`sim.env.SimEnv` with its expert, and log it through ``sim.logging.write_observation``.

``run_episode`` is a plain function of (task, seed, config): everything random comes from the
seed, time is simulation time, so the same arguments give the same episode, byte for byte.
"""

from __future__ import annotations

import datetime as _dt
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ghost_logs.errors import SimError
from ghost_logs.log.records import EpisodeInfo, EpisodeOutcome, StepOutcome, SubGoal
from ghost_logs.subgoals import DEFAULT_CLOSE_BELOW_M, extract_subgoals, subgoals_from_events
from sim.closed_loop import Expert
from sim.config import EpisodeConfig, RecoveryConfig
from sim.dart import DartNoise
from sim.env import SimEnv
from sim.logging import write_observation
from sim.observation import Observation


@dataclass
class EpisodeResult:
    """What happened, step by step. ``keypoints`` (T, 4, 3) m; ``actions`` (T, 10) or None (human)."""

    task: str
    embodiment: str
    seed: int
    info: EpisodeInfo
    keypoints: np.ndarray           # as logged (human: with tracker noise)
    true_keypoints: np.ndarray      # (T, 4, 3) noise-free
    confidence: np.ndarray          # (T, 4)
    gripper_opening_m: np.ndarray   # (T,) true fingertip / thumb-index distance
    commanded_opening_m: np.ndarray  # (T,)
    closed: np.ndarray              # (T,) commanded state
    actions: np.ndarray | None
    events: list[tuple[int, str]]   # (step, "close" | "open") as commanded by the demonstrator
    subgoals: list[SubGoal]
    outcomes: list[StepOutcome]
    outcome: EpisodeOutcome
    path: Path | None = None
    expert_actions: np.ndarray | None = None  # (T, 10) the clean actions, when DART noise was executed
    recovery: list[str] = field(default_factory=list)  # (T,) the recovery kind of each step, "" none
    expert_failure: str = ""        # why the demonstrator stopped short of the task ("" it did not)
    # seconds the step loop's thread spent in the writer: handing each step over (inline: encoding
    # it), waiting for the step still being encoded, and closing the file
    writer_s: float = 0.0

    @property
    def num_steps(self) -> int:
        return len(self.keypoints)


@dataclass
class _Trace:
    """The per-step arrays of a demonstration, filled as it runs."""

    kp: list[np.ndarray] = field(default_factory=list)
    true_kp: list[np.ndarray] = field(default_factory=list)
    conf: list[np.ndarray] = field(default_factory=list)
    closed: list[bool] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    expert_actions: list[np.ndarray] = field(default_factory=list)
    recovery: list[str] = field(default_factory=list)

    def add(self, obs: Observation, action: np.ndarray, clean: np.ndarray, recovery: str) -> None:
        self.kp.append(obs.keypoints)
        self.true_kp.append(obs.true_keypoints)
        self.conf.append(obs.keypoint_confidence)
        self.closed.append(bool(action[9] < DEFAULT_CLOSE_BELOW_M))  # the commanded state
        self.actions.append(action)
        self.expert_actions.append(clean)
        self.recovery.append(recovery)


class _StepSink:
    """Writes observations to the episode writer (or nowhere). Encoding (JPEG, CDR, zstd) of step
    k runs on a background thread while step k+1 is simulated and rendered: both release the GIL."""

    def __init__(self, writer: Any, background: bool) -> None:
        self.writer = writer
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="episode-writer") \
            if writer is not None and background else None
        self._pending: Future | None = None
        self.loop_s = 0.0  # time the caller's thread spent in put (EpisodeResult.writer_s)

    def put(self, obs: Observation, action: np.ndarray, expert_action: np.ndarray | None, recovery: str) -> None:
        if self.writer is None:
            return
        t = time.perf_counter()
        self.wait()  # one step in flight at most; re-raises a refused step here
        kw = dict(action=action, expert_action=expert_action, recovery=recovery)
        if self._pool is None:
            write_observation(self.writer, obs, **kw)
        else:
            self._pending = self._pool.submit(write_observation, self.writer, obs, **kw)
        self.loop_s += time.perf_counter() - t

    def wait(self) -> None:
        if self._pending is not None:
            pending, self._pending = self._pending, None
            pending.result()

    def close(self, exc: BaseException | None) -> None:
        """Stop the encoding thread. With ``exc`` the writer is aborted (it keeps the steps so far
        as an incomplete episode, or nothing when no step was written); without, it has finished."""
        try:
            if exc is None:
                self.wait()
            elif self._pending is not None:
                try:
                    self._pending.result()
                except BaseException:  # noqa: S110 - the first error is the one reported
                    pass
                self._pending = None
            if exc is not None and self.writer is not None:
                self.writer.abort(exc)
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)


def _open_writer(env: SimEnv, path: str | Path, overwrite: bool) -> Any:
    from ghost_logs.log.writer import EpisodeWriter

    # Sim time from a fixed epoch; of the wall clock only the date goes into the record, so a
    # re-recording on the same day is byte-identical.
    today = _dt.datetime.now(_dt.UTC).date().isoformat()
    return EpisodeWriter(path, env.info, cameras=env.camera_specs() if env.render else [],
                         start_time_ns=env.start_time_ns, jpeg_quality=env.cfg.scene.jpeg_quality,
                         overwrite=overwrite, recorded_at=today).open()


def _demonstrate(env: SimEnv, max_steps: int, sink: _StepSink) -> tuple[_Trace, Expert]:
    """The one step loop: observe, ask the expert, (DART: add noise,) log, step. Returns the
    trace and the expert (its own record of when it closed and opened, its recoveries)."""
    trace = _Trace()
    obs = env.reset()
    expert = env.expert()
    rec = env.cfg.recovery
    dart = DartNoise(rec.dart_noise_m, rec.dart_lever_m, env.rng("dart")) if rec.dart_noise_m > 0 else None
    for _ in range(max_steps):
        clean = expert.act(obs)
        if expert.done:
            break
        action = clean if dart is None else dart(clean)
        sink.put(obs, action, None if dart is None else clean, expert.recovery)
        trace.add(obs, action, clean, expert.recovery)
        obs = env.step(action)
    return trace, expert


def _subgoals(env: SimEnv, trace: _Trace, events: list[tuple[int, str]]) -> list[SubGoal]:
    kp = np.array(trace.kp)
    if env.human:  # annotated, as a person would mark where each sub-goal ends
        return subgoals_from_events(events, kp, source="annotation")
    return extract_subgoals(np.array(trace.actions)[:, 9], kp)


def _outcome(outcomes: list[StepOutcome]) -> EpisodeOutcome:
    """k-step success: the leading run of successful task steps."""
    done = 0
    for o in outcomes:
        if not o.success:
            break
        done += 1
    first_fail = next((o for o in outcomes if not o.success), None)
    return EpisodeOutcome(
        success=done == len(outcomes), steps_completed=done, steps_total=len(outcomes), score=done / len(outcomes),
        failure_reason="" if first_fail is None else f"{first_fail.label}: {first_fail.failure_reason}",
    )


def recovery_extra(expert: Expert, recovery: list[str]) -> dict[str, str]:
    """The record's ``extra`` fields of a demonstration's recoveries (none when it had none):
    ``recovery`` the first kind ("miss": a deliberate miss, then a re-grasp; "regrasp"; "replace"),
    ``recovery_kinds`` every kind in order, ``recovery_steps`` how many steps they took,
    ``expert_failure`` why the expert stopped short of the task."""
    kinds = list(dict.fromkeys(k for k in recovery if k))
    out = {"recovery": kinds[0], "recovery_kinds": ",".join(kinds),
           "recovery_steps": str(sum(bool(k) for k in recovery))} if kinds else {}
    if expert.failure:
        out["expert_failure"] = expert.failure
    return out


def _finish(sink: _StepSink, subgoals: list[SubGoal], outcomes: list[StepOutcome], outcome: EpisodeOutcome,
            extra: dict[str, str]) -> None:
    if sink.writer is None:
        return
    sink.wait()
    for sg in subgoals:
        sink.writer.write_subgoal(sg)
    for o in outcomes:
        sink.writer.write_outcome(o)
    sink.writer.finish(outcome, extra=extra)


def check_recovery(rec: RecoveryConfig, embodiment: str) -> None:
    """Refuse what a recovery option cannot do for ``embodiment`` (before any work starts)."""
    if rec.dart_noise_m > 0 and embodiment == "human":
        raise SimError("DART noise (--dart-noise-m) is for robot episodes: a human episode logs no action "
                       "to label with the expert's; drop the option or record --embodiment robot")


def run_episode(
    task_name: str,
    seed: int,
    embodiment: str = "robot",
    cfg: EpisodeConfig | None = None,
    path: str | Path | None = None,
    *,
    variant: str | None = None,
    overwrite: bool = False,
    render_unlogged: bool = False,
) -> EpisodeResult:
    """Run one demonstration; with ``path`` it is logged there as an MCAP episode (cameras
    rendered when ``cfg.scene.render``). Failed demonstrations are kept and logged with their outcome.

    ``render_unlogged`` renders every step even without ``path`` and drops the images: the bare
    loop that ``bench.sim`` compares recording against.
    """
    cfg = cfg or EpisodeConfig()
    check_recovery(cfg.recovery, embodiment)
    with SimEnv(task_name, seed, embodiment, cfg, variant, render=path is not None or render_unlogged) as env:
        sink = _StepSink(_open_writer(env, path, overwrite) if path is not None else None, cfg.background_writer)
        try:
            trace, expert = _demonstrate(env, cfg.max_steps, sink)
            T = len(trace.kp)
            events = [(s, e) for s, e in expert.events if s < T]
            subgoals = _subgoals(env, trace, events)
            # decided on the state after the last logged step: reported at that step
            outcomes = [replace(o, step=min(o.step, T - 1)) for o in env.step_status()]
            outcome = _outcome(outcomes)
            t = time.perf_counter()
            _finish(sink, subgoals, outcomes, outcome, recovery_extra(expert, trace.recovery))
            sink.loop_s += time.perf_counter() - t
        except BaseException as exc:
            sink.close(exc)
            raise
        sink.close(None)
    actions = np.array(trace.actions)
    true_kp = np.array(trace.true_kp)
    return EpisodeResult(
        task=env.task.name, embodiment=embodiment, seed=env.seed, info=env.info, keypoints=np.array(trace.kp),
        true_keypoints=true_kp, confidence=np.array(trace.conf),
        gripper_opening_m=np.linalg.norm(true_kp[:, 1] - true_kp[:, 2], axis=1), commanded_opening_m=actions[:, 9],
        closed=np.array(trace.closed), actions=None if env.human else actions, events=events, subgoals=subgoals,
        outcomes=outcomes, outcome=outcome, path=None if path is None else Path(path),
        expert_actions=np.array(trace.expert_actions) if cfg.recovery.dart_noise_m > 0 and not env.human else None,
        recovery=list(trace.recovery), expert_failure=expert.failure, writer_s=sink.loop_s,
    )
