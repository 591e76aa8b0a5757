"""The composition probe: does one task's motion solve another task's scene?

Runs the robot expert in the scene of ``scene_task`` while it believes the object goes where
``motion_task`` puts it (only :meth:`sim.expert.Planner.target_receptacle` is replaced); the
success checks stay ``scene_task``'s. If carrying a mug to "the bin" also passes
``mug-on-table``, a policy that learned mug-in-bin passes the held-out task by accident.

``python -m sim.probe [--layout default|paper] [--seeds 10]`` prints both probes.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace

from sim.config import LAYOUTS, EpisodeConfig
from sim.env import SimEnv
from sim.model import SceneConfig
from sim.objects import RECEPTACLES
from sim.tasks import get_task

PROBES = (("mug-in-bin", "mug-on-table"), ("mug-on-table", "mug-in-bin"))  # (motion, scene)


@dataclass(frozen=True)
class ProbeResult:
    seed: int
    success: bool
    failure_reason: str


def run_probe(motion_task: str, scene_task: str, seed: int, layout: str = "default",
              max_steps: int = 300) -> ProbeResult:
    cfg = EpisodeConfig(scene=SceneConfig(render=False), layout=layout)
    believed_name = get_task(motion_task).receptacle
    with SimEnv(scene_task, seed, "robot", cfg) as env:
        obs = env.reset()
        expert = env.expert()
        if believed_name in env.layout.receptacles:  # it is in the scene: the motion goes there
            believed = env.scene.receptacles[believed_name]
        else:  # the paper's layout has one receptacle: the motion's, where the scene's stands
            believed = replace(RECEPTACLES[believed_name], pos=env.scene.receptacle.pos)
        expert.planner.target_receptacle = lambda: believed  # type: ignore[method-assign]
        while obs.step < max_steps:
            action = expert.act(obs)
            if expert.done:
                break
            obs = env.step(action)
        place = env.step_status()[-1]
        ok = all(s.success for s in env.step_status())
        return ProbeResult(seed, ok, "" if ok else place.failure_reason)


def main() -> None:
    p = argparse.ArgumentParser(description="the composition probe (docs/sim.md)")
    p.add_argument("--layout", choices=LAYOUTS, default="default", help="scene layout to probe")
    p.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1")
    a = p.parse_args()
    for motion, scene in PROBES:
        res = [run_probe(motion, scene, s, a.layout) for s in range(a.seeds)]
        n_ok = sum(r.success for r in res)
        print(f"layout {a.layout}: {motion} motion in the {scene} scene: {n_ok}/{len(res)} succeed")
        for r in res:
            if not r.success:
                print(f"  seed {r.seed}: {r.failure_reason}")


if __name__ == "__main__":
    main()
