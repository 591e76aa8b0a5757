"""Measured success rates of the two demonstrators on seeds 0-39 per task (physics only), default
layout. The robot's scripted teleoperator must succeed on >= 95 %; the simulated human, whose
pinch holds only what lies between thumb and index, must succeed on >= 85 % per task and must
miss some pinches over all tasks (a rate measured, not built in): failed episodes, or pinches
that missed by the aim (not the deliberate misses of ``HumanConfig.miss_prob``) and were
re-grasped. The figures are in docs/sim.md: ``python -m pytest -q -s
tests/sim/test_success_rates.py`` prints them.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import pytest

from sim.config import EpisodeConfig
from sim.episode import run_episode
from sim.model import SceneConfig
from sim.tasks import task_names

SEEDS = range(40)


def _rate(args: tuple[str, str, str]) -> tuple[str, str, str, dict[int, str], list[int]]:
    task, embodiment, layout = args
    cfg = EpisodeConfig(scene=SceneConfig(render=False), layout=layout)
    failed, regrasped = {}, []
    for s in SEEDS:
        r = run_episode(task, s, embodiment, cfg)
        if not r.outcome.success:
            failed[s] = r.outcome.failure_reason
        if "regrasp" in r.recovery and "miss" not in r.recovery:
            regrasped.append(s)
    return task, embodiment, layout, failed, regrasped


@pytest.mark.slow
def test_demonstrator_success_rates_per_task() -> None:
    jobs = [(t, e, "default") for e in ("robot", "human") for t in task_names()]
    with ProcessPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(_rate, jobs))
    n = len(SEEDS)
    for t, e, layout, failed, regrasped in results:
        print(f"{layout:8s} {e:6s} {t:15s} {n - len(failed)}/{n}  failed: {failed}  re-grasped after a miss: {regrasped}")
    human_misses = 0
    for t, e, _, failed, regrasped in results:
        if e == "robot":
            assert len(failed) <= 2, (t, failed)  # >= 38/40 = 95 %
        else:
            assert len(failed) <= 6, (t, failed)  # >= 34/40 = 85 %
            assert all(r.startswith("grasp: ") or r.startswith("place: ") for r in failed.values())
            human_misses += len(failed) + len(regrasped)
    assert human_misses > 0  # the human can and does miss under its default noise
