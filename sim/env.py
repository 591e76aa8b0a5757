"""The closed-loop simulated ALOHA: ``SimEnv`` — reset, step an absolute 10-D action, observe.

One step loop for everything that moves in the sim: the demonstration recorder
(``sim.episode.run_episode``, ``ghost sim record``) and the rollout runner both drive a
:class:`SimEnv` and log its :class:`Observation` s through ``sim.logging.write_observation``.

Randomness: the seed is split (``np.random.SeedSequence(seed).spawn``) into independent streams
for the layout, the start pose, the demonstrator and the tracker, so a policy's rollout of a seed
sees the same scene and start pose as the expert's demonstration of it.

Time is simulation time (ROS ``use_sim_time``): observation ``k`` is at
``SIM_EPOCH_NS + round(k * 1e9 / fps)``, whatever the wall clock says.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from ghost_logs.errors import SimError
from ghost_logs.geometry import make_transform, matrix_from_rotation_6d, rotation_6d_from_matrix
from ghost_logs.log.records import CameraSpec, EpisodeInfo, StepOutcome
from ghost_logs.subgoals import DEFAULT_CLOSE_BELOW_M, DEFAULT_OPEN_ABOVE_M
from sim.closed_loop import Expert
from sim.config import EpisodeConfig, TrackerConfig, check_seed, effective_miss_prob
from sim.expert import Command, Planner, robot_action
from sim.geometry import top_down_rotation
from sim.gl import render_error, require_rendering
from sim.hand import hand_pose_for_grasp_centre
from sim.human import HumanPlanner
from sim.info import episode_info
from sim.model import EMBODIMENTS, MAX_OPENING_M
from sim.observation import Observation
from sim.scene import AlohaScene
from sim.tasks import Task, get_task

# Sim time zero: 2020-01-01T00:00:00Z. Fixed, so the same seed gives the same log times.
SIM_EPOCH_NS = 1_577_836_800_000_000_000
# Place succeeds once its check has held this many consecutive steps (resting, not bouncing).
PLACE_HOLD_STEPS = 3
# The target below this height has fallen off the table: the episode cannot recover.
FELL_BELOW_Z_M = -0.05
# Appended streams leave the earlier ones' draws as they were (SeedSequence children by index).
_STREAMS = ("layout", "start", "demonstrator", "tracker", "recovery", "dart")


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


class SimEnv:
    """One task episode in the MuJoCo ALOHA, stepped by absolute 10-D actions.

    Action (10,): position of keypoint 0 (robot: the ``ee`` origin, the gripper base; human: the
    palm) in m, 6D rotation of ``T_world_ee`` (first two columns), gripper / thumb-index opening m.
    The gripper counts as closed below 10 mm and open again above 15 mm (``ghost_logs.subgoals``'
    hysteresis): a human hand pinches what lies between thumb and index at that moment.
    """

    def __init__(self, task: str, seed: int, embodiment: str = "robot", cfg: EpisodeConfig | None = None,
                 variant: str | None = None, *, render: bool | None = None) -> None:
        self.cfg = cfg or EpisodeConfig()
        self.seed = check_seed(seed)
        if embodiment not in EMBODIMENTS:
            raise SimError(f"embodiment {embodiment!r} is not valid; choose one of {', '.join(EMBODIMENTS)}")
        self.task: Task = get_task(task)
        self.embodiment = embodiment
        self.human = embodiment == "human"
        self.variant = variant
        self.render = self.cfg.scene.render if render is None else bool(render) and self.cfg.scene.render
        if self.render:
            require_rendering()  # before a recorder opens a file for this episode
        self._seeds = dict(zip(_STREAMS, np.random.SeedSequence(self.seed).spawn(len(_STREAMS)), strict=True))
        self.layout = self.task.sample_layout(self._rng("layout"), variant, self.cfg.layout)
        start = self._rng("start")
        p = np.array([0.20, 0.42, 0.24]) + start.normal(0, 0.015, 3)  # over the front-right of the table
        self.start_pose: tuple[np.ndarray, np.ndarray] = (p, top_down_rotation(-np.pi / 2 + start.normal(0, 0.1)))
        self.scene = AlohaScene(self.layout, embodiment, self.cfg.scene)
        self.info: EpisodeInfo = episode_info(self.task, embodiment, self.seed, self.layout, self.cfg, variant)
        self._step = -1

    def _rng(self, stream: str) -> np.random.Generator:
        return np.random.default_rng(self._seeds[stream])

    # ------------------------------------------------------------------ the loop
    @property
    def start_time_ns(self) -> int:
        return SIM_EPOCH_NS

    def time_ns(self, step: int) -> int:
        return SIM_EPOCH_NS + round(step * 1e9 / self.cfg.scene.control_hz)

    def reset(self) -> Observation:
        """Put the scene in its start state, let arm and props settle, return observation 0."""
        sc = self.scene
        sc.reset()
        self._tracker = _Tracker(self.cfg.tracker, self._rng("tracker")) if self.human else None
        self._closed = False
        self._events: list[tuple[int, str]] = []
        self._grasp_at: int | None = None
        self._place_at: int | None = None
        self._place_run = 0
        self._reasons = ["the gripper never closed", "not attempted: the grasp has not succeeded"]
        self._fell = False
        self._step = 0
        self._apply(self.command_action(Command(*self.start_pose, MAX_OPENING_M, False)))
        sc.settle(self.cfg.settle_steps)
        return self._observe()

    def step(self, action: np.ndarray) -> Observation:
        """Apply ``action`` (10,) for one control period; return the next observation."""
        if self._step < 0:
            raise SimError("SimEnv.step before reset(): call env.reset() first")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (10,) or not np.all(np.isfinite(a)):
            raise SimError(f"action must be 10 finite numbers (position 3, rot6d 6, opening 1), got shape {a.shape}")
        if not self._closed and a[9] < DEFAULT_CLOSE_BELOW_M:
            self._closed = True
            self._events.append((self._step, "close"))
            if self.human:
                self.scene.close_hand()
        elif self._closed and a[9] > DEFAULT_OPEN_ABOVE_M:
            self._closed = False
            self._events.append((self._step, "open"))
            if self.human:
                self.scene.attach(None)
        self._apply(a)
        self.scene.step_physics()
        self._step += 1
        self._update_status()
        return self._observe()

    def _apply(self, a: np.ndarray) -> None:
        if self.human:
            R = matrix_from_rotation_6d(a[3:9])
            self.scene.set_hand(make_transform(R, a[:3]), float(a[9]))
        else:
            self.scene.apply_action(a)

    def command_action(self, cmd: Command) -> np.ndarray:
        """A demonstrator's grasp-centre command -> this embodiment's 10-D action."""
        if not self.human:
            return robot_action(cmd)
        T = hand_pose_for_grasp_centre(cmd.R, cmd.grasp_centre, cmd.opening_m)
        return np.concatenate([T[:3, 3], rotation_6d_from_matrix(cmd.R), [cmd.opening_m]])

    def _observe(self) -> Observation:
        sc = self.scene
        true_kp = sc.keypoints()
        if self._tracker is not None:
            kp, conf = self._tracker(true_kp)
            opening = float(np.linalg.norm(kp[1] - kp[2]))  # what the tracker sees
        else:
            kp, conf, opening = true_kp, np.ones(4), sc.gripper_opening_m()
        color, depth = self._render() if self.render else ({}, {})
        T = sc.ee_pose()
        return Observation(
            step=self._step, time_ns=self.time_ns(self._step), color=color, depth_mm=depth, keypoints=kp,
            gripper_opening_m=opening, gripper_closed=self._closed, ee_pose=T,
            joints=None if self.human else sc.joint_state(), instruction=self.info.instruction,
            proprio=np.concatenate([true_kp[0] if not self.human else kp[0], rotation_6d_from_matrix(T[:3, :3]),
                                    [opening]]),
            embodiment=self.embodiment, keypoint_source="tracker" if self.human else "fk",
            keypoint_confidence=conf, true_keypoints=true_kp,
        )

    def _render(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        try:
            return self.scene.render()
        except mujoco.FatalError as exc:  # the GL backend fails at its first use
            raise render_error(exc) from None

    # ------------------------------------------------------------------ success
    def _update_status(self) -> None:
        task, sc, k = self.task, self.scene, self._step
        target_z = sc.prop_pos(sc.layout.target)[2]
        self._fell = bool(target_z < FELL_BELOW_Z_M)
        if self._grasp_at is None and any(e == "close" for _, e in self._events):
            ok, why = task.check_step(0, sc)
            if ok:
                self._grasp_at = k
            self._reasons[0] = why
        if self._grasp_at is not None and self._place_at is None:
            ok, why = task.check_step(1, sc)
            self._place_run = self._place_run + 1 if ok else 0
            if self._place_run >= PLACE_HOLD_STEPS:
                self._place_at = k
            self._reasons[1] = why
        if self._fell:
            for i, at in enumerate((self._grasp_at, self._place_at)):
                if at is None:
                    self._reasons[i] = f"the {sc.layout.target} fell off the table"

    def step_status(self) -> list[StepOutcome]:
        """Per task step, in order: succeeded so far (the sim's checks), where, and why not."""
        at = (self._grasp_at, self._place_at)
        k = max(self._step, 0)
        return [
            StepOutcome(i, s.label, at[i] if at[i] is not None else k, at[i] is not None,
                        "" if at[i] is not None else self._reasons[i])
            for i, s in enumerate(self.task.steps)
        ]

    @property
    def done(self) -> bool:
        """Every task step has succeeded, or the target fell off the table."""
        return self._place_at is not None or self._fell

    @property
    def events(self) -> list[tuple[int, str]]:
        """(step, "close" | "open"): where the commanded gripper state changed (the hysteresis)."""
        return list(self._events)

    @property
    def step_index(self) -> int:
        return self._step

    @property
    def gripper_closed(self) -> bool:
        """The commanded gripper state (closed below 10 mm, open again above 15 mm)."""
        return self._closed

    @property
    def fell(self) -> bool:
        """The target has fallen off the table (the episode cannot recover)."""
        return self._fell

    # ------------------------------------------------------------------ the demonstrator and calibration
    def expert(self) -> Expert:
        """The scripted demonstrator of this embodiment (teleoperator / human) as a closed-loop
        policy (:class:`sim.closed_loop.Expert`), planned from the state the env is in now: at
        any step (made before reset(), it plans from the reset state, as at step 0)."""
        rng = self._rng("demonstrator")
        planner = HumanPlanner(self.scene, rng, self.cfg.expert, self.cfg.human) if self.human \
            else Planner(self.scene, rng, self.cfg.expert)
        return Expert(self, planner, self._rng("recovery"), miss_prob=self.miss_prob,
                      max_grasp_attempts=self.cfg.recovery.max_grasp_attempts)

    @property
    def miss_prob(self) -> float:
        """Chance of a deliberate first miss: the recorder's option, else the human's own default."""
        return effective_miss_prob(self.cfg, self.embodiment)

    def rng(self, stream: str) -> np.random.Generator:
        """A fresh generator of one of the episode seed's streams (``sim.env._STREAMS``)."""
        if stream not in _STREAMS:
            raise SimError(f"unknown random stream {stream!r}; streams: {', '.join(_STREAMS)}")
        return self._rng(stream)

    def camera_specs(self) -> list[CameraSpec]:
        """Calibration of every camera, the same objects the recorder logs."""
        return self.scene.camera_specs()

    def close(self) -> None:
        self.scene.close()

    def __enter__(self) -> SimEnv:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
