"""Run one demonstration episode (robot teleop expert or simulated human) and log it.

``run_episode`` is a plain function of (task, seed, config): everything random comes from
``np.random.default_rng(seed)``, so the same arguments give the same episode.
"""

from __future__ import annotations

import uuid
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ghost_logs.errors import SimError
from ghost_logs.geometry import make_transform
from ghost_logs.log.records import CameraSpec, EpisodeInfo, EpisodeOutcome, StepOutcome, SubGoal
from ghost_logs.subgoals import extract_subgoals, subgoals_from_events
from sim.expert import Command, ExpertConfig, Planner, robot_action
from sim.geometry import top_down_rotation
from sim.scene import EMBODIMENTS, AlohaScene, SceneConfig
from sim.tasks import Task, get_task

EPISODE_NAMESPACE = uuid.UUID("5b0c6a52-3f0e-4f43-9d1e-6f1d2a9c0b17")
MAX_SEED = 2**32 - 1


@dataclass
class TrackerConfig:
    """Simulated hand tracker (human demos): Gaussian noise and dropouts flagged by low confidence."""

    noise_m: float = 0.01            # std per axis of each keypoint
    dropout_prob: float = 0.02       # chance per step that tracking drops out
    dropout_steps: tuple[int, int] = (2, 6)
    dropout_confidence: float = 0.1  # confidence during a dropout (1 = sure)

    def __post_init__(self) -> None:
        if self.noise_m < 0:
            raise SimError(f"tracker noise_m must be >= 0, got {self.noise_m}")
        if not 0 <= self.dropout_prob <= 1:
            raise SimError(f"tracker dropout_prob must lie in [0, 1], got {self.dropout_prob}")
        if not 0 <= self.dropout_confidence <= 1:
            raise SimError(f"tracker dropout_confidence must lie in [0, 1], got {self.dropout_confidence}")


@dataclass
class EpisodeConfig:
    """Everything that shapes one recorded episode. CPU-sized defaults."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    settle_steps: int = 20           # control steps before recording (arm reaches its start pose)
    max_steps: int = 400
    background_writer: bool = True   # encode step k on a thread while step k+1 is simulated

    def __post_init__(self) -> None:
        if self.settle_steps < 0 or self.max_steps < 10:
            raise SimError(f"settle_steps must be >= 0 and max_steps >= 10, got {self.settle_steps}, {self.max_steps}")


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
    gripper_opening_m: np.ndarray   # (T,) measured (fingertip / thumb-index distance)
    commanded_opening_m: np.ndarray  # (T,)
    closed: np.ndarray              # (T,) commanded state
    actions: np.ndarray | None
    events: list[tuple[int, str]]   # (step, "close" | "open") as commanded by the demonstrator
    subgoals: list[SubGoal]
    outcomes: list[StepOutcome]
    outcome: EpisodeOutcome
    path: Path | None = None

    @property
    def num_steps(self) -> int:
        return len(self.keypoints)


def check_seed(seed: Any, what: str = "seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= int(seed) <= MAX_SEED:
        raise SimError(f"{what} {seed!r} is not valid: use an integer from 0 to {MAX_SEED}")
    return int(seed)


def episode_info(task: Task, embodiment: str, seed: int, variant: str, props: list[str], fps: float) -> EpisodeInfo:
    human = embodiment == "human"
    return EpisodeInfo(
        kind="human" if human else "teleop",
        embodiment="human-hand" if human else "aloha-right",
        task=task.name, instruction=task.instruction(variant), objects=props, variant=variant, source="sim",
        fps=fps, seed=seed, operator="simulated-human" if human else "scripted-expert",
        # Deterministic id: the same (task, embodiment, seed) is the same episode.
        episode_id=str(uuid.uuid5(EPISODE_NAMESPACE, f"{task.name}/{embodiment}/{seed}")),
        extra={"family": task.family, "receptacle": task.receptacle if hasattr(task, "receptacle") else ""},
    )


class _Tracker:
    """Adds tracker-like noise and dropouts to true hand keypoints."""

    def __init__(self, cfg: TrackerConfig, rng: np.random.Generator) -> None:
        self.cfg, self.rng = cfg, rng
        self.drop_left = 0
        self.last: np.ndarray | None = None

    def __call__(self, true_kp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, rng = self.cfg, self.rng
        if self.drop_left == 0 and rng.random() < c.dropout_prob:
            self.drop_left = int(rng.integers(c.dropout_steps[0], c.dropout_steps[1] + 1))
        if self.drop_left > 0 and self.last is not None:
            self.drop_left -= 1
            # A lost track holds its last estimate and drifts: the numbers are there, not to be trusted.
            kp = self.last + rng.normal(0, 3 * c.noise_m, true_kp.shape)
            conf = np.full(4, c.dropout_confidence)
        else:
            self.drop_left = max(self.drop_left - 1, 0)
            kp = true_kp + rng.normal(0, c.noise_m, true_kp.shape)
            conf = np.clip(rng.uniform(0.85, 1.0, 4), 0, 1)
        self.last = kp
        return kp, conf


def _start_pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Grasp-centre start position and orientation: hovering over the front-right of the table."""
    p = np.array([0.20, 0.42, 0.24]) + rng.normal(0, 0.015, 3)
    return p, top_down_rotation(-np.pi / 2 + rng.normal(0, 0.1))


def run_episode(
    task_name: str,
    seed: int,
    embodiment: str = "robot",
    cfg: EpisodeConfig | None = None,
    path: str | Path | None = None,
    *,
    variant: str | None = None,
    start_time_ns: int | None = None,
    overwrite: bool = False,
    render_unlogged: bool = False,
) -> EpisodeResult:
    """Run one episode; with ``path`` it is logged there as an MCAP episode (cameras rendered when
    ``cfg.scene.render``). Failed demonstrations are kept and logged with their outcome.

    ``render_unlogged`` renders every step even without ``path`` and drops the images: the bare
    loop that ``bench.sim`` compares recording against.
    """
    cfg = cfg or EpisodeConfig()
    seed = check_seed(seed)
    if embodiment not in EMBODIMENTS:
        raise SimError(f"embodiment {embodiment!r} is not valid; choose one of {', '.join(EMBODIMENTS)}")
    task = get_task(task_name)
    rng = np.random.default_rng(seed)
    layout = task.sample_layout(rng, variant)
    human = embodiment == "human"
    scene = AlohaScene(layout, embodiment, cfg.scene)
    try:
        return _run(task, seed, embodiment, cfg, scene, rng, human, path, start_time_ns, overwrite, render_unlogged)
    finally:
        scene.close()


def _run(task: Task, seed: int, embodiment: str, cfg: EpisodeConfig, scene: AlohaScene, rng: np.random.Generator,
         human: bool, path: str | Path | None, start_time_ns: int | None, overwrite: bool,
         render_unlogged: bool) -> EpisodeResult:
    layout = scene.layout
    planner = Planner(scene, rng, cfg.expert, human=human)
    start_gc, start_R = _start_pose(rng)
    planner.pos, planner.R = start_gc, start_R
    # Move to the start pose and let arm and props settle before the first logged step.
    _apply(scene, planner.current(), human)
    scene.settle(cfg.settle_steps)
    tracker = _Tracker(cfg.tracker, rng) if human else None
    info = episode_info(task, embodiment, seed, layout.target, list(layout.props), cfg.scene.control_hz)

    kps: list[np.ndarray] = []
    true_kps: list[np.ndarray] = []
    confs: list[np.ndarray] = []
    meas: list[float] = []
    cmd_open: list[float] = []
    closed: list[bool] = []
    actions: list[np.ndarray] = []
    grasp_ok_step: int | None = None
    grasp_reason = "the gripper never closed"
    after_close = False

    writer = None
    # Encoding (JPEG, CDR, zstd) runs on a background thread while the next step is simulated and
    # rendered: both release the GIL, and this machine has a second core for it.
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="episode-writer")
    pending: Future | None = None
    if path is not None:
        from ghost_logs.log.writer import EpisodeWriter

        cams: list[CameraSpec] = scene.camera_specs()
        writer = EpisodeWriter(path, info, cameras=cams if cfg.scene.render else [], start_time_ns=start_time_ns,
                               jpeg_quality=cfg.scene.jpeg_quality, overwrite=overwrite)
        writer.__enter__()
    try:
        for k, cmd in enumerate(planner.run(start_gc, start_R)):
            if k >= cfg.max_steps:
                break
            # ---- observe step k (before its command takes effect)
            true_kp = scene.keypoints()
            if tracker is not None:
                kp, conf = tracker(true_kp)
            else:
                kp, conf = true_kp, np.ones(4)
            action = None if human else robot_action(cmd)
            if after_close and grasp_ok_step is None:
                ok, why = task.check_step(0, scene)
                if ok:
                    grasp_ok_step = k
                else:
                    grasp_reason = why
            if writer is not None:
                color, depth = scene.render() if cfg.scene.render else ({}, {})
                if pending is not None:
                    pending.result()  # one step in flight at most; re-raises a refused step here
                pending = (pool.submit if cfg.background_writer else _now)(
                    writer.write_step,
                    keypoints=kp, keypoint_source="tracker" if human else "fk",
                    keypoint_confidence=None if not human else conf,
                    gripper_opening_m=scene.gripper_opening_m() if not human else float(np.linalg.norm(kp[1] - kp[2])),
                    gripper_closed=cmd.closed,
                    color=color, depth_mm=depth,
                    joints=None if human else scene.joint_state(), action=action,
                    ee_pose=None if human else scene.ee_pose(),
                )
            elif render_unlogged and cfg.scene.render:
                scene.render()
            kps.append(kp)
            true_kps.append(true_kp)
            confs.append(conf)
            meas.append(scene.gripper_opening_m())
            cmd_open.append(cmd.opening_m)
            closed.append(cmd.closed)
            if action is not None:
                actions.append(action)
            # ---- act
            if cmd.event == "close":
                after_close = True
                if human:
                    scene.attach(layout.target)
            elif cmd.event == "open" and human:
                scene.attach(None)
            _apply(scene, cmd, human)
            scene.step_physics()
        T = len(kps)
        # ---- outcomes: k-step success, steps in order
        outcomes = [StepOutcome(0, task.steps[0].label, grasp_ok_step if grasp_ok_step is not None else T - 1,
                                grasp_ok_step is not None, "" if grasp_ok_step is not None else grasp_reason)]
        place_ok, place_reason = task.check_step(1, scene)
        outcomes.append(StepOutcome(1, task.steps[1].label, T - 1, place_ok, place_reason))
        done = 0
        for o in outcomes:
            if not o.success:
                break
            done += 1
        first_fail = next((o for o in outcomes if not o.success), None)
        outcome = EpisodeOutcome(
            success=done == len(outcomes), steps_completed=done, steps_total=len(outcomes),
            score=done / len(outcomes),
            failure_reason="" if first_fail is None else f"{first_fail.label}: {first_fail.failure_reason}",
        )
        kp_arr = np.array(kps)
        events = [(s, e) for s, e in planner.events if s < T]
        if human:  # annotated, as a person would mark where each sub-goal ends
            subgoals = subgoals_from_events(events, kp_arr, source="annotation")
        else:
            subgoals = extract_subgoals(np.array(cmd_open), kp_arr)
        if writer is not None:
            if pending is not None:
                pending.result()
                pending = None
            for sg in subgoals:
                writer.write_subgoal(sg)
            for o in outcomes:
                writer.write_outcome(o)
            writer.outcome = outcome
            writer.__exit__(None, None, None)
            writer = None
    except BaseException as exc:
        if pending is not None:
            try:
                pending.result()
            except BaseException:  # noqa: S110 - the first error is the one reported
                pass
        if writer is not None:
            writer.__exit__(type(exc), exc, exc.__traceback__)
        raise
    finally:
        pool.shutdown(wait=True)
    return EpisodeResult(
        task=task.name, embodiment=embodiment, seed=seed, info=info, keypoints=kp_arr,
        true_keypoints=np.array(true_kps), confidence=np.array(confs),
        gripper_opening_m=np.array(meas), commanded_opening_m=np.array(cmd_open), closed=np.array(closed),
        actions=np.array(actions) if actions else None, events=events, subgoals=subgoals, outcomes=outcomes,
        outcome=outcome, path=None if path is None else Path(path),
    )


def _now(fn: Any, /, **kwargs: Any) -> Future:
    """Run ``fn`` at once and hand back a finished future (the synchronous path)."""
    f: Future = Future()
    try:
        f.set_result(fn(**kwargs))
    except BaseException as exc:  # noqa: BLE001 - re-raised by .result(), as from the thread
        f.set_exception(exc)
    return f


def _apply(scene: AlohaScene, cmd: Command, human: bool) -> None:
    if not human:
        scene.apply_action(robot_action(cmd))
        return
    # Hand frame origin = palm; the grasp centre sits ahead of it along the pointing axis.
    kp = AlohaScene._hand_keypoints(make_transform(cmd.R, np.zeros(3)), cmd.opening_m)
    scene.set_hand(make_transform(cmd.R, cmd.grasp_centre - kp[3]), cmd.opening_m)
