"""The closed-loop demonstrator: the scripted planner driven by what the simulator says happened.

:class:`Expert` can be made at any state of a :class:`sim.env.SimEnv` (after reset, or after a
policy has acted for a while). It reads the state — is the target held between the fingers (the
simulator's contacts / the hand's weld), standing upright, placed, fallen off the table; where the
gripper is and whether it is closed — and picks the part of the plan that fits:

- held: carry it to the receptacle and place it (:meth:`sim.expert.Planner.place`);
- placed and released: withdraw and settle;
- standing, not held: open if closed, rise clear of the props, approach, grasp, place;
- tipped over or fallen off the table: the task cannot be finished (``failure`` says why) and it
  holds still.

While acting it watches the state: a grasp that holds nothing (a miss: the object stays as the
gripper rises), an object lost while carrying (a drop: it falls away from the fingers) or knocked
over, or a plan that ended without the place check passing, make it plan again from the state
as it is now. Grasps are bounded (``RecoveryConfig.max_grasp_attempts``): a target that three
fresh aims could not hold is out of the expert's reach, and each attempt takes 25-35 steps
(about 2 s) of the episode's 400.

Started at reset with nothing going wrong it streams exactly the open-loop plan of
:meth:`sim.expert.Planner.run`: its checks draw no random numbers and change nothing.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np

from sim.checks import RESTING_SPEED_MPS, UPRIGHT_MIN_COS, prop_state
from sim.expert import Command, MissAim, Planner
from sim.hand import hand_keypoints
from sim.model import GRASP_CENTRE_X, GRIPPER_BASE_X, MAX_OPENING_M

# While it should be in hand, the target is lost (a miss: it stays as the gripper rises; a drop: it
# falls) when, for NOT_HELD_STEPS steps in a row, it has moved this far (m) relative to the grasp
# centre since the lift began *and* the fingers do not both touch it. Either alone happens in a
# clean carry: the contacts flicker (a plate held by its rim), a mug slips in the jaws and stays held.
LOST_M = 0.035
NOT_HELD_STEPS = 2
# The target moved this far (m, horizontally) while the gripper approached it: knocked, aim again.
KNOCKED_M = 0.03
# Steps to wait, after letting go, for a moving target to come to rest before deciding what to do.
MAX_REST_WAIT_STEPS = 15
# Plans in one expert's lifetime, at most (each re-plan follows a failure; bounds any loop).
MAX_PLANS = 8
# Steps to wait at the end for a placed object to count as resting (sim.env.PLACE_HOLD_STEPS).
MAX_WAITS = 6
HOLDING_PHASES = ("lift", "carry", "lower")
REACHING_PHASES = ("approach", "descend")


class Expert:
    """The embodiment's scripted demonstrator as a closed-loop policy: ``act(obs) -> (10,)``.

    It reads the scene itself (a teleoperator looking at the table), so ``obs`` is not used.
    ``done`` turns True at the first ``act`` after the plan has run out with the task done, or
    when it cannot be finished; ``failure`` then says why ("" when done). That call and every
    later one return the last action again (hold still). ``recovery`` is the kind of recovery
    the last action belongs to ("miss": a deliberate miss, "regrasp": a re-grasp after a miss or a
    drop, "replace": a re-grasp of a placed object that did not stay; "" otherwise), ``kinds``
    every kind so far in order. ``env`` is the :class:`sim.env.SimEnv` it acts in (which makes
    it: ``env.expert()``).
    """

    def __init__(self, env: Any, planner: Planner, recovery_rng: np.random.Generator, *,
                 miss_prob: float = 0.0, max_grasp_attempts: int = 3) -> None:
        self.env, self.planner = env, planner
        self.max_grasp_attempts = max_grasp_attempts
        # drawn whatever the probability, so the draws after it do not depend on it
        self._miss = MissAim.draw(recovery_rng) if recovery_rng.random() < miss_prob else None
        self.done = False
        self.failure = ""
        self.recovery = ""
        self.kinds: list[str] = []
        self._attempts = self._plans = self._waits = self._not_held = 0
        self._hold_ref: np.ndarray | None = None
        self._label = ""
        self._aim_xy: np.ndarray | None = None
        at_reset = env.step_index <= 0  # made at reset (or before it: the state reset will make)
        planner.step = max(env.step_index, 0)
        if not at_reset:
            self._sync_gripper()  # so that holding still, if it must, holds where the gripper is
        self._plan = self._plan_from_state(at_reset)
        self._last: Command = planner.current()

    @property
    def events(self) -> list[tuple[int, str]]:
        """(step, "close" | "open") as the demonstrator commanded them."""
        return list(self.planner.events)

    def act(self, obs: object = None) -> np.ndarray:
        if not self.done:
            self._watch()
        while not self.done:
            try:
                self._last = next(self._plan)
                break
            except StopIteration:
                if not self.done:  # a re-plan may have found the task impossible
                    self._at_end()
        self.recovery = "" if self.done else self._label
        return self.env.command_action(self._last)

    # ------------------------------------------------------------------ the state
    def _target(self) -> str:
        return self.env.layout.target

    def _held(self) -> bool:
        """Closed on the target, both fingers touching it (the sim's contacts / the hand's weld)."""
        s = prop_state(self.env.scene, self._target())
        return s.held_left and s.held_right and self.env.gripper_closed

    def _gripper_now(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Grasp centre (3,), orientation (3, 3) and opening (m) of the gripper as it is now."""
        sc = self.env.scene
        if self.env.human:  # the hand stands where it was commanded (a mocap body)
            T = sc.hand_pose_commanded
            return hand_keypoints(T, sc.commanded_aperture_m)[3], T[:3, :3].copy(), float(sc.commanded_aperture_m)
        T = sc.ee_pose()
        R = T[:3, :3]
        return T[:3, 3] + R[:, 0] * (GRASP_CENTRE_X - GRIPPER_BASE_X), R.copy(), sc.gripper_opening_m()

    # ------------------------------------------------------------------ planning
    def _plan_from_state(self, at_reset: bool = False) -> Iterator[Command]:
        """The first plan: at reset today's open-loop plan from the start pose (the arm stands
        there: reset settles it), else a re-plan from the gripper as it is."""
        p = self.planner
        if not at_reset:
            return self._replan("regrasp")
        p.pos, p.R = self.env.start_pose[0].copy(), self.env.start_pose[1].copy()

        def first() -> Iterator[Command]:  # decided at the first act (made before reset, there is no state yet)
            yield from self._decide(at_reset=True)
        return first()

    def _sync_gripper(self) -> None:
        p, env = self.planner, self.env
        p.pos, p.R, opening = self._gripper_now()
        p.closed = env.gripper_closed
        p.opening = 0.0 if p.closed else float(np.clip(opening, 0.0, MAX_OPENING_M))

    def _replan(self, kind: str) -> Iterator[Command]:
        """Plan again from the actual state. Unless the target is in hand: first open, rise clear
        of the props and let the target come to rest, so that what is decided is where it lies."""
        p = self.planner
        self._sync_gripper()
        if not self._held():
            # letting go of a miss or a drop is part of the re-grasp; at the end of a plan it may
            # turn out that the object is placed after all (it was still moving)
            self._label = kind if kind == "regrasp" else ""
            yield from p.let_go(p.hover_z())
            for _ in range(MAX_REST_WAIT_STEPS):
                if prop_state(self.env.scene, self._target()).speed_mps <= RESTING_SPEED_MPS:
                    break
                yield from p.hold(1)
        yield from self._decide(kind=kind)

    def _decide(self, at_reset: bool = False, kind: str = "regrasp") -> Iterator[Command]:
        """The part of the plan that fits the state (module docstring)."""
        env, p = self.env, self.planner
        self._plans += 1
        s = prop_state(env.scene, self._target())
        status = env.step_status()
        if env.fell:
            return self._fail(f"the {self._target()} fell off the table")
        if self._plans > MAX_PLANS:
            return self._fail(f"gave up after {MAX_PLANS} plans")
        if s.held_left and s.held_right and env.gripper_closed:  # open fingers touching it: wedged, not held
            self._label = ""
            return p.place()
        if status[-1].success or env.task.check_step(len(status) - 1, env.scene)[0]:
            self._label = ""
            return self._withdraw()
        if s.up_z < UPRIGHT_MIN_COS:
            return self._fail(f"the {self._target()} has tipped over (up axis z = {s.up_z:.2f}); "
                              "a top-down grasp cannot stand it up")
        return self._pick_and_place(at_reset, kind)

    def _pick_and_place(self, at_reset: bool, kind: str) -> Iterator[Command]:
        p = self.planner
        miss, self._miss = self._miss, None
        if miss is None:
            if self._attempts >= self.max_grasp_attempts:
                return self._fail(f"{self._attempts} grasps of the {self._target()} failed")
            self._attempts += 1
        self._label = "miss" if miss is not None else ("" if at_reset else kind)
        if self._label:
            self.kinds.append(self._label)
        self._aim_xy = self.env.scene.prop_pos(self._target())[:2]

        def plan() -> Iterator[Command]:
            yield from p.pick(miss)
            yield from p.place()
        return plan()

    def _withdraw(self) -> Iterator[Command]:
        p = self.planner
        if p.closed:
            yield from p.gripper(p.pre_open, False)
        yield from p.withdraw()

    def _fail(self, reason: str) -> Iterator[Command]:
        self.failure, self.done = reason, True
        return iter(())

    # ------------------------------------------------------------------ watching
    def _watch(self) -> None:
        """Plan again when the state says the plan in progress cannot work."""
        env, phase = self.env, self.planner.phase
        if env.fell:
            self._plan = self._fail(f"the {self._target()} fell off the table")
            return
        if phase in HOLDING_PHASES:
            rel = env.scene.prop_pos(self._target()) - self._gripper_now()[0]
            if self._hold_ref is None:
                self._hold_ref = rel  # where the object sat relative to the grasp centre as the lift began
            away = float(np.linalg.norm(rel - self._hold_ref)) > LOST_M
            self._not_held = self._not_held + 1 if away and not self._held() else 0
            if self._not_held >= NOT_HELD_STEPS or not env.gripper_closed:
                self._hold_ref, self._not_held = None, 0
                self._plan = self._replan("regrasp")
            elif phase != "lift" and self._label in ("miss", "regrasp", "replace"):
                self._label = ""  # carried: the recovery is over
            return
        self._hold_ref, self._not_held = None, 0
        if phase in REACHING_PHASES and self._aim_xy is not None:
            s = prop_state(env.scene, self._target())
            moved = float(np.linalg.norm(s.pos[:2] - self._aim_xy))
            if moved > KNOCKED_M or (s.up_z < UPRIGHT_MIN_COS and s.speed_mps <= RESTING_SPEED_MPS):
                self._aim_xy = None
                self._plan = self._replan("regrasp")

    def _at_end(self) -> None:
        """The plan ran out: done if the task is, else plan again from the state."""
        if all(o.success for o in self.env.step_status()):
            self.done = True
            return
        placed = self.env.task.check_step(len(self.env.task.steps) - 1, self.env.scene)[0]
        if placed and self._waits < MAX_WAITS:
            self._waits += 1
            self._plan = self.planner.hold(1)  # placed, not yet resting for long enough: wait
            return
        if placed:  # resting placed, yet the sim's checks never saw the grasp (a policy's doing)
            self.done = True
            return
        self._plan = self._replan("replace")
