"""``ghost sim ...`` commands, plugged in through the ``ghost.commands`` entry point."""

from __future__ import annotations

import argparse

from ghost_logs.cli.common import add_executor, add_options, executor_spec
from sim.config import LAYOUTS
from sim.model import EMBODIMENTS, SceneConfig


def _tasks(args: argparse.Namespace) -> int:
    from sim.tasks import all_tasks

    for t in all_tasks():
        steps = ", ".join(s.label for s in t.steps)
        print(f"{t.name:<16} {t.family:<15} steps: {steps:<13} {t.description}")
    return 0


def _record(args: argparse.Namespace) -> int:
    from ghost_logs.log.reader import EpisodeReader
    from sim.record import RecordingInterrupted, RecordJob, record_episodes

    job = RecordJob(args.task, args.embodiment, args.episodes, args.seed, args.workspace, args.workers,
                    width=args.width, height=args.height, overwrite=args.overwrite, layout=args.layout,
                    miss_prob=args.miss_prob, dart_noise_m=args.dart_noise_m, executor=executor_spec(args),
                    resume=args.resume)
    try:
        paths = record_episodes(job, progress=not args.quiet)
    except RecordingInterrupted as stop:
        print(f"interrupted: kept {len(stop.finished)} finished episode(s) in {args.workspace}/episodes"
              + "".join(f"\n  incomplete (the steps recorded so far): {p}" for p in stop.incomplete))
        return 130
    ok = 0
    for p in paths:
        with EpisodeReader(p) as r:
            ok += bool(r.record.outcome.success)
    print(f"wrote {len(paths)} episodes to {args.workspace}/episodes ({ok} successful demonstrations)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="simulated ALOHA: tasks and demonstration recording")
    simsub = p.add_subparsers(dest="sim_command", metavar="SIM_COMMAND", required=True)
    t = simsub.add_parser("tasks", help="list the registered tasks")
    t.set_defaults(func=_tasks)
    r = simsub.add_parser("record", help="record scripted teleop or simulated human demonstrations")
    r.add_argument("--task", required=True, help="task name (see `ghost sim tasks`)")
    r.add_argument("--embodiment", choices=EMBODIMENTS, default="robot",
                   help="robot: the scripted teleoperator on the ALOHA arm; human: the simulated hand")
    r.add_argument("--episodes", type=int, default=1, help="number of episodes to record")
    r.add_argument("--seed", type=int, default=0, help="command seed; episode seeds derive from it")
    add_options(r, workspace="(episodes are written to DIR/episodes/)", quiet=True)
    r.add_argument("--workers", type=int, default=1, help="processes recording in parallel")
    add_executor(r)
    r.add_argument("--width", type=int, default=SceneConfig.width, help="camera width, pixels")
    r.add_argument("--height", type=int, default=SceneConfig.height, help="camera height, pixels")
    r.add_argument("--layout", choices=LAYOUTS, default="default",
                   help="default: bin and toy table both in the scene, mugs and plates; "
                        "paper: the paper's single receptacle at the centre-back")
    r.add_argument("--overwrite", action="store_true", help="replace existing episode files")
    r.add_argument("--resume", action="store_true",
                   help="keep the complete episodes of an earlier run of this command, record the rest")
    r.add_argument("--miss-prob", type=float, default=None, metavar="P",
                   help="recovery demos: chance that an episode's first grasp is a deliberate miss, then "
                        "re-grasped (default 0; the human's own default 0.05)")
    r.add_argument("--dart-noise-m", type=float, default=None, metavar="SIGMA",
                   help="recovery demos (robot): execute the expert's action plus Gaussian noise of SIGMA m on "
                        "its position (DART); the clean action is logged on /action/expert")
    r.set_defaults(func=_record)
