"""π_hi at a rollout's first call, on layouts no demo had: does it read the instruction?

``python -m bench.first_call --hi RUN[,RUN...] -w W [--eval-seed 7300000] [--trials 30]
[--task plate-on-table --task mug-on-table]`` builds each trial's scene as ``ghost eval`` does
(``SimEnv`` of the trial seed at 160x120), runs π_hi once on the first observation through the live
path (``training.live.learned.LiveInputs``, the rollout's own), and compares with the simulator:

- the grasp-centre error of the sampled goal and of the top component against the true first
  sub-goal (``sim.oracle.true_subgoals``), median in cm;
- which prop the goal's grasp centre lies nearest to (in the table plane), against the named one: the
  share of trials where π_hi picked the object the instruction names. The scene holds three props of
  the task's kind and one of the other, so a π_hi that ignores the instruction picks it about a
  quarter to a third of the time.

No rollout runs; a trial costs one expert replay (the true sub-goals) and one π_hi call per run.

``--compare-inputs`` also records the demonstration of the first trial's scene (same seed, same
layout) into a temporary workspace and prints, input by input, the largest and mean absolute
difference between π_hi's live batch at the first call and the dataset's sample at step 0 of that
recording: the check that the live path feeds π_hi what training fed it.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from ghost_logs.errors import GhostError

TASKS = ("plate-on-table", "mug-on-table")


def _nearest(props: dict[str, np.ndarray], goal_kp: np.ndarray) -> str:
    return min(props, key=lambda name: float(np.linalg.norm(props[name][:2] - goal_kp[3][:2])))


def first_calls(runs: list[str], workspace: str, tasks: tuple[str, ...] = TASKS, *, eval_seed: int = 7_300_000,
                trials: int = 30, width: int = 160, height: int = 120) -> list[dict[str, object]]:
    """One row per (run, task): ``n``, ``sampled_err_cm`` / ``mode_err_cm`` (medians), ``sampled_named`` /
    ``mode_named`` (share of trials whose goal is nearest the named prop)."""
    import torch

    from sim.config import EpisodeConfig
    from sim.env import SimEnv
    from sim.model import SceneConfig
    from sim.oracle import true_subgoals
    from training.eval.seeds import eval_seeds
    from training.live.learned import LiveInputs
    from training.runs import load_policy

    cfg = EpisodeConfig(scene=SceneConfig(width=width, height=height))
    policies = {r: load_policy(r, workspace) for r in runs}
    acc: dict[tuple[str, str], dict[str, list[float]]] = {}
    for task in tasks:
        for seed in eval_seeds(eval_seed, trials):
            with SimEnv(task, seed, "robot", cfg) as env:
                obs = env.reset()
                true_kp = true_subgoals(env)[0].keypoints
                props = {name: np.asarray(env.scene.prop_pos(name)) for name in env.layout.props}
                inputs = LiveInputs(env, workspace, "cpu")
                for run, pol in policies.items():
                    g = pol.model.predict_goal(inputs.hi_batch(pol.preprocess, obs), k=5,
                                               generator=torch.Generator().manual_seed(seed))
                    mode = g.all_means[0, g.log_weights[0].argmax()].double().numpy()
                    sample = g.sample[0].double().numpy()
                    d = acc.setdefault((run, task), {k: [] for k in ("se", "me", "sn", "mn")})
                    d["se"].append(float(np.linalg.norm(sample[3] - true_kp[3])))
                    d["me"].append(float(np.linalg.norm(mode[3] - true_kp[3])))
                    d["sn"].append(float(_nearest(props, sample) == env.layout.target))
                    d["mn"].append(float(_nearest(props, mode) == env.layout.target))
    return [{"run": run, "task": task, "n": len(d["se"]), "sampled_err_cm": 100 * float(np.median(d["se"])),
             "mode_err_cm": 100 * float(np.median(d["me"])), "sampled_named": float(np.mean(d["sn"])),
             "mode_named": float(np.mean(d["mn"]))} for (run, task), d in acc.items()]


def compare_inputs(run: str, workspace: str, task: str, seed: int, width: int = 160, height: int = 120
                   ) -> dict[str, tuple[float, float]]:
    """``{input: (max abs diff, mean abs diff)}`` between the live first-call batch and the dataset
    sample at step 0 of the demo recorded from the same seed (``seed``: an episode seed)."""
    import tempfile
    from pathlib import Path

    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.catalog.splits import create_split
    from sim.config import EpisodeConfig
    from sim.env import SimEnv
    from sim.episode import run_episode
    from sim.model import SceneConfig
    from training.data import HiDataConfig, HiDataset, split_episodes
    from training.live.learned import LiveInputs
    from training.runs import load_policy

    cfg = EpisodeConfig(scene=SceneConfig(width=width, height=height))
    pol = load_policy(run, workspace)
    with SimEnv(task, seed, "robot", cfg) as env:
        live = LiveInputs(env, workspace, "cpu").hi_batch(pol.preprocess, env.reset())
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "episodes").mkdir()
        run_episode(task, seed, "robot", cfg, Path(tmp) / "episodes" / "demo.mcap")
        index_workspace(tmp)
        create_split(tmp, "demo", "true", val_frac=0.0, seed=0)
        _, eps = split_episodes(tmp, "demo")
        ds = HiDataset(eps, pol.preprocess, tmp, HiDataConfig(), progress=False)
        sample = ds[int(np.flatnonzero(ds.samples[:, 1] == 0)[0])]
    out = {}
    for key in ("rgb", "patch_xyz", "patch_valid", "gripper", "instruction_emb", "embodiment"):
        d = np.abs(np.asarray(sample[key], np.float64) - live[key][0].double().numpy())
        out[key] = (float(d.max()), float(d.mean()))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.first_call", description=__doc__.split("\n\n")[0])
    p.add_argument("--hi", required=True, help="π_hi run(s), comma-separated (ids or folders)")
    p.add_argument("-w", "--workspace", required=True)
    p.add_argument("--eval-seed", type=int, default=7_300_000)
    p.add_argument("--trials", type=int, default=30)
    p.add_argument("--task", action="append", help="task (repeat; default plate-on-table and mug-on-table)")
    p.add_argument("--compare-inputs", action="store_true",
                   help="also compare the first run's live inputs with the recorded demo of the first scene")
    a = p.parse_args(argv)
    try:
        import torch

        torch.set_num_threads(1)
        rows = first_calls([r for r in a.hi.split(",") if r], a.workspace, tuple(a.task or TASKS),
                           eval_seed=a.eval_seed, trials=a.trials)
    except GhostError as exc:
        print(f"first_call: error: {exc}", file=sys.stderr)
        return 2
    if a.compare_inputs:
        from training.eval.seeds import eval_seeds

        task = (a.task or TASKS)[0]
        diffs = compare_inputs(a.hi.split(",")[0], a.workspace, task, eval_seeds(a.eval_seed, 1)[0])
        print(f"inputs at the first call vs step 0 of the recorded demo ({task}, first scene): "
              + "; ".join(f"{k} max {mx:.4g} mean {mn:.4g}" for k, (mx, mn) in diffs.items()))
    print("| π_hi run | task | n | grasp err sampled / top cm | named object picked, sampled / top |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['run']} | {r['task']} | {r['n']} | {r['sampled_err_cm']:.1f} / {r['mode_err_cm']:.1f} | "
              f"{r['sampled_named']:.2f} / {r['mode_named']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
