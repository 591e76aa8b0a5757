"""How often the closed-loop expert finishes the task from the state a failing policy left.

``python -m bench.expert_recovery [--seeds 25] [--embodiments robot human] [--workers 2]``

Per task and seed (physics only): a seeded *perturbing policy* drives the env for a random number
of steps, then ``env.expert()`` takes over from that state and runs until it is done (or the step
budget ends). Three perturbing policies, one per seed in turn:

- ``offset``: the expert with every position displaced by a constant 2-5 cm (horizontal, random
  direction, up to 1 cm up or down) plus 3 mm of noise per step: it misses, bumps and drops;
- ``drop``: the expert, clean, but its gripper opens at a random step while it carries the object;
- ``random``: random waypoints over the front of the table at 0.2 m/s with the gripper opened and
  closed at random.

The policy then holds its last action until the target has come to rest (at most 20 steps), and
hands over. A case is *recoverable* when, at the hand-over, the sim says the target is on the table (not
fallen off) and upright (``sim.checks.UPRIGHT_MIN_COS``, held or not), and the task is not done yet;
success is every task step's check (``SimEnv.step_status``). Unrecoverable cases count whether
the expert said so (``Expert.failure``). Prints one line per case to stderr and a markdown table.
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from sim.checks import RESTING_SPEED_MPS, UPRIGHT_MIN_COS, prop_state
from sim.config import EpisodeConfig
from sim.env import SimEnv
from sim.expert import Command
from sim.geometry import top_down_rotation
from sim.model import MAX_OPENING_M, SceneConfig
from sim.tasks import task_names

PERTURBATIONS = ("offset", "drop", "random")
PERTURB_STEPS = (10, 110)     # the perturbing policy acts for this many steps (uniform, inclusive)
HANDOVER_MAX_STEPS = 400      # the expert's budget after the hand-over
REST_WAIT_STEPS = 20          # then it holds its last action until the target is at rest, at most this long


@dataclass(frozen=True)
class Case:
    task: str
    embodiment: str
    seed: int
    perturbation: str
    steps: int                # the perturbing policy's steps
    recoverable: bool
    why: str                  # the state at the hand-over
    success: bool
    reported: str             # the expert's failure, "" none


class _Random:
    """Random waypoints over the front of the table at 0.2 m/s; the gripper toggled at random."""

    def __init__(self, env: SimEnv, rng: np.random.Generator) -> None:
        self.env, self.rng = env, rng
        self.pos, self.yaw, self.opening = env.start_pose[0].copy(), -np.pi / 2, MAX_OPENING_M
        self.target = self.pos

    def __call__(self, obs: object) -> np.ndarray:
        rng = self.rng
        if np.linalg.norm(self.target - self.pos) < 1e-3:
            self.target = np.array([rng.uniform(-0.05, 0.3), rng.uniform(0.25, 0.6), rng.uniform(0.02, 0.2)])
            self.yaw = rng.uniform(-np.pi, 0.0)
            if rng.random() < 0.4:
                self.opening = 0.0 if self.opening > 0 else MAX_OPENING_M
        d = self.target - self.pos
        step = 0.2 / self.env.cfg.scene.control_hz
        self.pos = self.target.copy() if np.linalg.norm(d) <= step else self.pos + d / np.linalg.norm(d) * step
        return self.env.command_action(Command(self.pos, top_down_rotation(self.yaw), self.opening, False))


def _perturbing_policy(env: SimEnv, kind: str, rng: np.random.Generator):  # noqa: ANN202 - a callable
    if kind == "random":
        return _Random(env, rng)
    ex = env.expert()
    if kind == "offset":
        d = rng.normal(size=2)
        offset = np.array([*(d / np.linalg.norm(d) * rng.uniform(0.02, 0.05)), rng.uniform(-0.01, 0.01)])

        def act(obs: object) -> np.ndarray:
            a = ex.act(obs)
            a[:3] += offset + rng.normal(0, 0.003, 3)
            return a
        return act

    def drop(obs: object) -> np.ndarray:  # clean until the carry, then the gripper opens
        a = ex.act(obs)
        if ex.planner.phase in ("carry", "lower"):
            a[9] = MAX_OPENING_M
        return a
    return drop


def run_case(task: str, embodiment: str, seed: int) -> Case:
    cfg = EpisodeConfig(scene=SceneConfig(render=False), max_steps=HANDOVER_MAX_STEPS)
    rng = np.random.default_rng([seed, 7])
    kind = PERTURBATIONS[seed % len(PERTURBATIONS)]
    k = int(rng.integers(PERTURB_STEPS[0], PERTURB_STEPS[1] + 1))
    with SimEnv(task, seed, embodiment, cfg) as env:
        obs = env.reset()
        policy = _perturbing_policy(env, kind, rng)
        a = None
        for _ in range(k):
            a = policy(obs)
            obs = env.step(a)
            if env.done:
                break
        for _ in range(REST_WAIT_STEPS):  # the policy stops (holds its last action) until the target rests
            if env.done or prop_state(env.scene, env.layout.target).speed_mps <= RESTING_SPEED_MPS:
                break
            obs = env.step(a)
        s = prop_state(env.scene, env.layout.target)
        held = s.held_left and s.held_right and env.gripper_closed
        if env.done:
            why = "fell off the table" if env.fell else "already done"
        elif s.up_z < UPRIGHT_MIN_COS:
            why = f"tipped over (up z {s.up_z:.2f})" + (", held" if held else "")
        else:
            why = "held" if held else "upright, not held"
        recoverable = why in ("held", "upright, not held")
        ex = env.expert()
        for _ in range(HANDOVER_MAX_STEPS):
            a = ex.act(obs)
            if ex.done or env.done:
                break
            obs = env.step(a)
        ok = all(o.success for o in env.step_status())
        return Case(task, embodiment, seed, kind, k, recoverable, why, ok, ex.failure)


def _job(args: tuple[str, str, int]) -> Case:
    c = run_case(*args)
    print(f"{c.task:15s} {c.embodiment:6s} seed {c.seed:3d} {c.perturbation:7s} k={c.steps:3d} {c.why:28s} "
          f"{'ok' if c.success else 'FAILED'} {c.reported}", file=sys.stderr, flush=True)
    return c


def table(cases: list[Case]) -> str:
    rows = ["| embodiment | perturbation | recoverable: succeeded | unrecoverable: failure reported |",
            "|---|---|---|---|"]
    for emb in dict.fromkeys(c.embodiment for c in cases):
        for kind in (*PERTURBATIONS, "all"):
            cs = [c for c in cases if c.embodiment == emb and kind in ("all", c.perturbation)]
            rec = [c for c in cs if c.recoverable]
            unrec = [c for c in cs if not c.recoverable and c.why != "already done"]
            ok = sum(c.success for c in rec)
            said = sum(bool(c.reported) for c in unrec)
            rate = f"{ok}/{len(rec)} = {100 * ok / len(rec):.1f} %" if rec else "-"
            rows.append(f"| {emb} | {kind} | {rate} | {said}/{len(unrec)} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="closed-loop expert recovery from perturbed states (docs/sim.md)")
    p.add_argument("--seeds", type=int, default=25, help="seeds 0..N-1 per task and embodiment")
    p.add_argument("--embodiments", nargs="+", default=["robot", "human"], choices=["robot", "human"])
    p.add_argument("--workers", type=int, default=2, help="processes")
    a = p.parse_args(argv)
    jobs = [(t, e, s) for e in a.embodiments for t in task_names() for s in range(a.seeds)]
    with ProcessPoolExecutor(max_workers=a.workers) as pool:
        cases = list(pool.map(_job, jobs))
    print(table(cases))
    failed = [c for c in cases if c.recoverable and not c.success]
    for c in failed:
        print(f"recoverable, failed: {c.task} {c.embodiment} seed {c.seed} ({c.perturbation}, {c.why}): {c.reported}")


if __name__ == "__main__":
    main()
