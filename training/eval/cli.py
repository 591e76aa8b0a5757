"""``ghost eval``, ``ghost report`` and ``ghost relabel``, plugged in through the ``ghost.commands`` entry point."""

from __future__ import annotations

import argparse
from pathlib import Path

from ghost_logs.cli.common import add_executor, add_options, executor_spec, existing_workspace
from training.eval.config import RolloutConfig
from training.registry import evaluable, methods


def _eval_workspace(workspace: str) -> None:
    """``ghost eval`` writes rollouts and indexes them into an existing workspace, never a new folder a typo names."""
    from ghost_logs import storage
    from ghost_logs.errors import TrainingError

    if storage.is_url(workspace):  # its runs and catalog are in its local cache folder
        existing_workspace(workspace)
        return
    if not Path(workspace).is_dir():
        raise TrainingError(f"-w {workspace}: the eval workspace does not exist (rollouts and the catalog go there); "
                            f"pass an existing one, or create it: `mkdir -p {workspace}` (then `ghost index -w {workspace}`)")


def _eval(args: argparse.Namespace) -> int:
    from training.cli import require_positive

    require_positive(args, "trials", "workers", "max_steps", "action_horizon", "width", "height")
    if not args.goal_noise_m >= 0 or args.goal_noise_m == float("inf"):  # NaN fails the first test
        from ghost_logs.errors import TrainingError

        raise TrainingError(f"--goal-noise-m {args.goal_noise_m}: give a finite distance >= 0 in metres")
    _eval_workspace(args.workspace)
    executor = executor_spec(args)
    from training.eval.config import EvalSpec
    from training.eval.evaluate import evaluate

    cfg = RolloutConfig(max_steps=args.max_steps, action_horizon=args.action_horizon, width=args.width,
                        height=args.height, device=args.device, goal_noise_m=args.goal_noise_m,
                        hi_replan=args.hi_replan)
    spec = EvalSpec(method=args.method, runs={"hi": args.hi, "lo": args.lo, "run": args.run}, label=args.label or "",
                    rollout=cfg)
    s = evaluate(spec, args.task, args.trials, args.seed, args.workspace, progress=not args.quiet,
                 workers=executor if executor.kind == "ray" else args.workers)
    ok = sum(r.success for r in s.results)
    print(f"{spec.label}: {ok}/{len(s.results)} successful ({100 * s.success_rate:.1f}%), "
          f"{s.resumed} resumed from an earlier run; rollouts in {s.folder}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from ghost_logs.cli.common import print_frame
    from training.eval.report import KEYPOINTS, format_markdown, paper_table, report_table

    existing_workspace(args.workspace)  # before the catalog's "no catalog yet; run ghost index" would mislead
    df = report_table(args.workspace, args.where)
    if args.format == "markdown":
        print(format_markdown(df))
    elif args.format == "table":  # the paper's cells, aligned; one goal-error column unless --wide
        cells = paper_table(df)
        if not args.wide:
            cells = cells.drop(f"goal err {n} med/p90 m" for n in KEYPOINTS if n != "center").rename(
                {"goal err center med/p90 m": "center err med/p90 m"})
        print_frame(cells, "table", wide=args.wide)
    else:  # numbers at full precision
        print_frame(df, args.format)
    return 0


def _relabel(args: argparse.Namespace) -> int:
    from training.eval.relabel import relabel

    existing_workspace(args.workspace)
    results = relabel(args.episodes, args.workspace, args.tol_m)
    for r in results:
        if not args.quiet or r.refused:
            print(r.line())
    return 1 if any(r.refused for r in results) else 0


def register(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser("eval", help="roll a method out in the sim on held-out seeds; every rollout is an episode")
    e.add_argument("--method", required=True, choices=evaluable(),
                   help="; ".join(f"{n}: {methods()[n].summary}" for n in evaluable()))
    e.add_argument("--task", required=True, action="append",
                   help="task to evaluate (see `ghost sim tasks`); repeat for several")
    e.add_argument("--trials", type=int, default=30, help="trials per task (paper: 30)")
    e.add_argument("--seed", type=int, default=0, help="eval command seed; trial seeds derive from it")
    for role, what in (("hi", "the high level's run"), ("lo", "the low level's run"), ("run", "the policy's run")):
        users = [n for n in evaluable() if role in (methods()[n].eval_runs or {})]
        e.add_argument(f"--{role}", help=f"{what}: id or folder ({', '.join(users) or 'no method'})")
    e.add_argument("--label", help="row name in the report (default: the method), e.g. ghost-robot-only")
    add_options(e, workspace="holding runs/ (rollouts go to episodes/rollouts/)", quiet=True)
    e.add_argument("--workers", type=int, default=1, help="rollout processes in parallel")
    add_executor(e)
    e.add_argument("--max-steps", type=int, default=RolloutConfig.max_steps, help="time limit per rollout, control steps")
    e.add_argument("--action-horizon", type=int, default=RolloutConfig.action_horizon,
                   help="actions of each predicted chunk executed before re-planning")
    e.add_argument("--width", type=int, default=RolloutConfig.width, help="camera width of the rollout, pixels")
    e.add_argument("--height", type=int, default=RolloutConfig.height, help="camera height of the rollout, pixels")
    e.add_argument("--device", default="cpu", help="torch device for the policies (cpu, cuda)")
    e.add_argument("--goal-noise-m", type=float, default=0.0,
                   help="oracle: displace each true sub-goal by this many metres in a seeded random direction "
                        "(default label: oracle-noiseX)")
    e.add_argument("--hi-replan", choices=["chunk", "gripper"], default="chunk",
                   help="ghost: π_hi predicts before every chunk (chunk, the paper), or again only after the gripper "
                        "opened or closed (gripper: a sub-goal's goal is held until its event)")
    e.set_defaults(func=_eval)

    r = sub.add_parser("report", help="the paper's tables from the catalog's rollout episodes")
    add_options(r, workspace="holding catalog.duckdb", table="table")
    r.add_argument("--where", help="catalog predicate over episodes narrowing the rollouts, e.g. \"task = 'mug-on-table'\"")
    r.set_defaults(func=_report)

    from training.eval.relabel import REPLAY_TOL_M

    lb = sub.add_parser("relabel", help="DAgger: label sim rollouts with the expert's action at every state they reached")
    lb.add_argument("episodes", nargs="+", help="rollout episode files or folders of them")
    add_options(lb, workspace="holding the rollouts (copies go to episodes/relabelled/)", quiet=True)
    lb.add_argument("--tol-m", type=float, default=REPLAY_TOL_M,
                    help="largest replayed-vs-logged keypoint distance accepted, m")
    lb.set_defaults(func=_relabel)
