"""The expert's sub-goal oracle: the sub-goals of the scripted demonstration of an env's own seed,
and which of them the closed-loop expert would head for from a state (:class:`PickPlaceGoals`):
one rule, used live by the runner's goal tracker and offline by ``ghost relabel``.

It sits above :mod:`sim.episode` (it replays a demonstration) so that :mod:`sim.env` needs no
recorder: the layers run ``env`` < ``episode`` < ``oracle``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ghost_logs.log.records import StepOutcome, SubGoal
from sim.env import SimEnv
from sim.episode import run_episode


def true_subgoals(env: SimEnv) -> list[SubGoal]:
    """The sub-goals of the expert's demonstration of ``env``'s task, seed, embodiment, settings and
    variant: replayed once in a twin env without rendering, extracted as the recorder extracts them.

    A replay costs a whole episode of physics: call it once per rollout."""
    return list(run_episode(env.task.name, env.seed, env.embodiment, env.cfg, variant=env.variant).subgoals)


# ----------------------------------------------------------------------------- the next sub-goal from a state
HELD_LIFT_M = 0.01  # a target this far above its rest with the gripper closed is in hand


@dataclass(frozen=True)
class TargetState:
    """The task's target prop at one step, as the closed-loop expert reads it."""

    closed: bool          # the gripper is closed
    contacts: bool        # both fingers touch the target (the sim's contacts; they flicker on a held plate's rim)
    placed: bool          # the task's place check has passed
    upright: bool         # standing on the table (a tipped or fallen prop ends what the expert can do)
    pos: np.ndarray       # (3,) m, world
    lift_m: float = 0.0   # height above where it rested at reset
    over_receptacle: bool = False  # its centre lies over the task's receptacle (in the bin, on the table)

    @property
    def held(self) -> bool:
        """Closed on it: both fingers touching, or lifted off its rest away from its receptacle
        (a held plate's contacts flicker; one resting on a raised toy table is lifted, not held)."""
        return self.closed and (self.contacts or (self.lift_m > HELD_LIFT_M and not self.over_receptacle))


def target_state(env: SimEnv, statuses: list[StepOutcome] | None = None) -> TargetState:
    """The target's state in ``env`` now (the task's target prop and receptacle); ``statuses``:
    ``env.step_status()`` where the caller has it already."""
    from sim.checks import UPRIGHT_MIN_COS, prop_state

    name = env.layout.target
    ps = prop_state(env.scene, name)
    placed = any(s.success and s.label == "place" for s in (env.step_status() if statuses is None else statuses))
    rec = env.scene.receptacle
    over = bool(np.all(np.abs(np.asarray(ps.pos[:2]) - np.asarray(rec.pos)) < np.asarray(rec.inner_half_m)))
    return TargetState(bool(env.gripper_closed), bool(ps.held_left and ps.held_right), placed,
                       ps.up_z >= UPRIGHT_MIN_COS and not env.fell, np.array(ps.pos, dtype=np.float64),
                       float(ps.pos[2] - ps.initial_pos[2]), over)


@dataclass(frozen=True)
class PickPlaceGoals:
    """A pick-and-place demonstration's sub-goals by role: indices of its grasp (the last before
    the place), its place (the last release) and its withdrawal (the final sub-goal)."""

    demo: list[SubGoal]
    grasp: int
    place: int

    @classmethod
    def of(cls, demo: list[SubGoal]) -> PickPlaceGoals | None:
        """The place is the last release, the grasp the last grasp before it (a demonstration that
        missed first reads grasp, release, grasp, release, final); None unless it ends grasp ...
        release, final."""
        demo = sorted(demo, key=lambda sg: sg.step)
        if not demo or demo[-1].label != "final":
            return None
        place = next((i for i in range(len(demo) - 2, -1, -1) if demo[i].label == "release"), None)
        grasp = next((i for i in range(place - 1, -1, -1) if demo[i].label == "grasp"), None) if place is not None else None
        if grasp is None or place is None:
            return None
        return cls(demo, grasp, place)

    def next_from(self, s: TargetState, start: TargetState) -> tuple[int, np.ndarray] | None:
        """What the closed-loop expert does next from state ``s`` (``start``: the state at reset):
        (index into the demo, keypoints (4, 3) m), or None when the target tipped over or fell.

        - placed, or let go over its receptacle (settling: the place check passes only once it
          rests): the withdrawal;
        - held: the place;
        - tipped over or off the table: None (the expert cannot go on from here);
        - otherwise: the grasp, translated with the target from where it stood at reset (a close
          on air, a push: aim again). Translated, not turned: the expert aims in the world frame
          (a plate's rim on the side facing the robot, a mug's jaw angle folded to one half-turn),
          so a turned prop keeps the grasp's direction."""
        last = len(self.demo) - 1
        if (s.placed or (s.over_receptacle and not s.closed)) and not s.held:
            return last, np.asarray(self.demo[last].keypoints, dtype=np.float64)
        if s.held:
            return self.place, np.asarray(self.demo[self.place].keypoints, dtype=np.float64)
        if not s.upright:
            return None
        g0 = np.asarray(self.demo[self.grasp].keypoints, dtype=np.float64)  # (4, 3) m
        return self.grasp, g0 + (s.pos - start.pos)
