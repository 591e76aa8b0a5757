"""Each scripted expert succeeds on >= 95 % of 40 seeds per task (physics only, no rendering).

The measured rates are written to docs/sim.md; seeds 0-39 of ``run_episode`` (not derived seeds).
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import pytest

from sim.episode import EpisodeConfig, run_episode
from sim.scene import SceneConfig
from sim.tasks import task_names

SEEDS = range(40)


def _rate(args: tuple[str, str]) -> tuple[str, str, list[int]]:
    task, embodiment = args
    cfg = EpisodeConfig(scene=SceneConfig(render=False))
    failed = [s for s in SEEDS if not run_episode(task, s, embodiment, cfg).outcome.success]
    return task, embodiment, failed


@pytest.mark.slow
def test_expert_success_rate_per_task() -> None:
    jobs = [(t, "robot") for t in task_names()] + [(t, "human") for t in task_names()]
    with ProcessPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(_rate, jobs))
    report = {f"{t}/{e}": f"{len(SEEDS) - len(f)}/{len(SEEDS)} failed seeds {f}" for t, e, f in results}
    print(report)
    for t, e, failed in results:
        assert len(failed) <= 2, (t, e, report[f"{t}/{e}"])  # >= 38/40 = 95 %
