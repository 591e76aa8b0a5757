"""How much goal error π_lo tolerates: the oracle's success as its true goals are displaced.

``python -m bench.goal_noise --lo RUN -w W [--trials 30] [--eval-seed 0] [--workers 1]
[--noise 0,0.01,0.02,0.03,0.05,0.08] [--task plate-on-table --task mug-on-table]`` runs
``ghost eval --method oracle --goal-noise-m X`` for each X (resumable: each X has its own rollout
folder) and prints one markdown row per (task, X): successes, success with its 95% percentile
bootstrap CI (``ghost_logs.analysis.stats.bootstrap_ci``, as ``ghost report``), and n.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from ghost_logs.errors import GhostError
from training.eval.config import EvalSpec, RolloutConfig

NOISE_M = (0.0, 0.01, 0.02, 0.03, 0.05, 0.08)
TASKS = ("plate-on-table", "mug-on-table")


def noisy_method() -> str:
    """The evaluated method whose policy displaces its true goals (the oracle)."""
    from training.registry import evaluable, get_method

    names = [n for n in evaluable() if get_method(n).goal_noise]
    if len(names) != 1:
        raise GhostError(f"expected one method that takes goal noise, found {names}")
    return names[0]


def curve(lo: str, workspace: str, tasks: tuple[str, ...] = TASKS, noise_m: tuple[float, ...] = NOISE_M, *,
          trials: int = 30, eval_seed: int = 0, workers: int = 1, rollout: RolloutConfig | None = None,
          progress: bool = True) -> list[dict[str, object]]:
    """One row per (task, X): ``task``, ``goal_noise_m``, ``successes``, ``n``, ``success_pct``, ``hw_pct``."""
    from dataclasses import replace

    from ghost_logs.analysis.stats import bootstrap_ci
    from training.eval.evaluate import evaluate

    base = rollout or RolloutConfig()
    specs = [EvalSpec(noisy_method(), {"lo": lo}, rollout=replace(base, goal_noise_m=x)) for x in noise_m]  # validates every X first
    rows = []
    for x, spec in zip(noise_m, specs, strict=True):
        results = evaluate(spec, list(tasks), trials, eval_seed, workspace, workers=workers, progress=progress).results
        for task in tasks:
            ok = np.array([r.success for r in results if r.task == task], dtype=np.float64)
            ci = bootstrap_ci(ok)
            rows.append({"task": task, "goal_noise_m": x, "successes": int(ok.sum()), "n": len(ok),
                         "success_pct": ci.mean_pct, "hw_pct": ci.half_width_pct})
    return rows


def markdown(rows: list[dict[str, object]]) -> str:
    lines = ["| task | goal noise m | success % (95% CI) | successes / n |", "|---|---|---|---|"]
    lines += [f"| {r['task']} | {r['goal_noise_m']:g} | {r['success_pct']:.1f} ± {r['hw_pct']:.1f} | "
              f"{r['successes']}/{r['n']} |" for r in rows]
    return "\n".join(lines)


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"--noise {text!r}: give comma-separated metres, e.g. 0,0.01,0.02") from None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.goal_noise", description=__doc__.split("\n\n")[0])
    p.add_argument("--lo", required=True, help="the π_lo run (id or folder) the oracle drives")
    p.add_argument("-w", "--workspace", required=True, help="the workspace holding the run; rollouts go there")
    p.add_argument("--trials", type=int, default=30)
    p.add_argument("--eval-seed", type=int, default=0, help="eval command seed (held out from the demos)")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--noise", type=_floats, default=NOISE_M, help="comma-separated goal noise levels, m")
    p.add_argument("--task", action="append", help=f"task (repeat; default {' and '.join(TASKS)})")
    p.add_argument("--max-steps", type=int, default=RolloutConfig.max_steps)
    p.add_argument("--device", default="cpu")
    a = p.parse_args(argv)
    try:
        rows = curve(a.lo, a.workspace, tuple(a.task or TASKS), a.noise, trials=a.trials, eval_seed=a.eval_seed,
                     workers=a.workers, rollout=RolloutConfig(max_steps=a.max_steps, device=a.device))
    except GhostError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
