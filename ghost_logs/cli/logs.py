"""``ghost logs info|check|recover``."""

from __future__ import annotations

import argparse
import json
import sys

from ghost_logs.log.check import check_file
from ghost_logs.log.info import episode_info, format_info
from ghost_logs.log.recover import recover


def _info(args: argparse.Namespace) -> int:
    info = episode_info(args.file)
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0


def _check(args: argparse.Namespace) -> int:
    bad = 0
    for path in args.files:
        problems = check_file(path, deep=args.deep)
        if problems:
            bad += 1
            for p in problems:
                print(f"{path}: INVALID: {p}" if not p.startswith(str(path)) else f"INVALID: {p}")
        elif not args.quiet:
            print(f"{path}: ok")
    if bad:
        print(f"{bad} of {len(args.files)} files invalid", file=sys.stderr)
    return 1 if bad else 0


def _recover(args: argparse.Namespace) -> int:
    n = recover(args.input, args.output, overwrite=args.overwrite)
    print(f"recovered {n} complete steps into {args.output} (status: incomplete)")
    return 0


def _view(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ghost_logs.catalog.episode_view import sidecar_annotations
    from ghost_logs.log.rerun_view import export_rrd

    out = Path(args.rrd) if args.rrd else Path(args.file).with_suffix(".rrd")
    export_rrd(args.file, out, images=not args.no_images, every=args.every,
               annotations=sidecar_annotations(Path(args.file)))
    print(f"wrote {out}; open it with `rerun {out}`")
    return 0


def _synth(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tqdm import tqdm

    from ghost_logs.testing.episodes import write_synthetic_episode

    out = Path(args.workspace) / "episodes"
    for i in tqdm(range(args.episodes), desc="synthetic episodes", unit="ep"):
        seed = args.seed + i
        path = write_synthetic_episode(out / f"synthetic-{seed:05d}.mcap", num_steps=args.steps, seed=seed,
                                       success=i % 4 != 3)
        tqdm.write(str(path))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    logs = sub.add_parser("logs", help="inspect, validate and repair episode files")
    lsub = logs.add_subparsers(dest="logs_command", metavar="COMMAND", required=True)

    p = lsub.add_parser("info", help="topics, counts, duration, cameras and the episode record of a file")
    p.add_argument("file")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=_info)

    p = lsub.add_parser("check", help="validate episode files; exit 1 if any is invalid")
    p.add_argument("files", nargs="+")
    p.add_argument("--deep", action="store_true", help="decode every image, not only the first of each stream")
    p.add_argument("--quiet", "-q", action="store_true", help="print only problems")
    p.set_defaults(func=_check)

    p = lsub.add_parser("recover", help="rebuild a valid (incomplete) episode from a file whose writer died")
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=_recover)

    p = lsub.add_parser("view", help="export an episode to a Rerun recording (.rrd) for 3D replay")
    p.add_argument("file")
    p.add_argument("--rrd", help="output path (default: FILE with .rrd suffix)")
    p.add_argument("--no-images", action="store_true", help="keypoints, sub-goals and cameras only")
    p.add_argument("--every", type=int, default=1, help="log every N-th step")
    p.set_defaults(func=_view)

    p = lsub.add_parser("synth", help="write small synthetic episodes (try the tools without a simulator)")
    p.add_argument("--workspace", required=True)
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--steps", type=int, default=45)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_synth)
