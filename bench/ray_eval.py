"""``ghost eval`` on a Ray cluster against the local process pool, same machine, same run:
``python -m bench.ray_eval [--trials 20] [--workers 2] [--repeats 3] [--task mug-in-bin]``.

Each repeat evaluates the scripted expert on ``--trials`` held-out seeds twice, into fresh
workspaces (nothing resumed): once in a local pool of ``--workers`` processes, once as Ray tasks on
a local cluster of ``--workers`` CPUs started once beforehand (as ``ray start --head`` would; its
start is printed apart). The order alternates between repeats, so a load change on a shared machine
hits both; the figure is the median of each and their ratio. Rollouts at the ``ghost eval``
defaults (160x120, up to 300 steps); no catalog indexing (it is the same either way).
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path


def _one(executor: str, trials: int, workers: int, task: str, seed: int) -> float:
    from ghost_logs.executors import ExecutorSpec
    from training.eval.config import EvalSpec
    from training.eval.evaluate import evaluate

    with tempfile.TemporaryDirectory(prefix="ghost-ray-eval-") as ws:
        t0 = time.perf_counter()
        s = evaluate(EvalSpec("expert"), [task], trials, seed, Path(ws), progress=False, index=False,
                     workers=ExecutorSpec(executor) if executor == "ray" else workers)
        seconds = time.perf_counter() - t0
    assert len(s.results) == trials and s.resumed == 0
    return seconds


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.ray_eval", description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--workers", type=int, default=2, help="local pool processes = Ray cluster CPUs")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--task", default="mug-in-bin")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    import ray

    os.environ.setdefault("MUJOCO_GL", "egl")
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    from ghost_logs.executors import RAY_NICENESS_ENV

    os.environ.setdefault(RAY_NICENESS_ENV, "0")  # workers at the local pool's priority, as --executor ray starts them
    t0 = time.perf_counter()
    ray.init(num_cpus=a.workers, include_dashboard=False, logging_level="WARNING", log_to_driver=False)
    print(f"ray cluster of {a.workers} CPUs started in {time.perf_counter() - t0:.1f} s (not in the figures)")
    times: dict[str, list[float]] = {"local": [], "ray": []}
    try:
        for r in range(a.repeats):
            for ex in ("local", "ray") if r % 2 == 0 else ("ray", "local"):
                times[ex].append(_one(ex, a.trials, a.workers, a.task, a.seed))
                print(f"repeat {r + 1}: {ex:<5} {times[ex][-1]:6.1f} s", flush=True)
    finally:
        ray.shutdown()
    local, on_ray = statistics.median(times["local"]), statistics.median(times["ray"])
    print(f"ghost eval --method expert --trials {a.trials} ({a.task}), {a.workers} workers, median of {a.repeats}: "
          f"local pool {local:.1f} s, ray {on_ray:.1f} s, ray/local {on_ray / local:.3f}")
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
