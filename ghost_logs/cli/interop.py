"""``ghost export lerobot``: a split as a LeRobot v3.0 dataset (thin wrapper over
:mod:`ghost_logs.interop.lerobot`; ``ghost ingest lerobot`` is the other way)."""

from __future__ import annotations

import argparse

from ghost_logs.cli.common import add_executor, add_options, executor_spec


def _export_lerobot(args: argparse.Namespace) -> int:
    from ghost_logs.interop.lerobot.export import export_lerobot

    r = export_lerobot(args.workspace, args.split, args.out, part=args.part, video=args.video,
                       cameras=args.cameras or None, depth=not args.no_depth, progress=not args.quiet,
                       workers=args.workers, executor=executor_spec(args))
    print(f"wrote {r.out}: {r.episodes} episode{'s' if r.episodes != 1 else ''}, {r.frames} frames (LeRobot v3.0)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from ghost_logs.interop.lerobot.export import PARTS
    from ghost_logs.interop.lerobot.video import DEFAULT_VIDEO, VIDEO_CHOICES

    export = sub.add_parser("export", help="write a split in another project's dataset format (LeRobot v3.0)",
                            description="Write a split's episodes as another project's dataset. See docs/interop.md.")
    esub = export.add_subparsers(dest="export_command", metavar="FORMAT", required=True)
    p = esub.add_parser("lerobot", help="a LeRobot v3.0 dataset folder (LeRobotDataset loads it)")
    p.add_argument("split", metavar="SPLIT", help="split name (ghost split list)")
    p.add_argument("out", metavar="OUT", help="dataset folder to create (must not exist)")
    p.add_argument("--part", choices=PARTS, default="train", help="which episodes of the split (default train)")
    p.add_argument("--video", choices=VIDEO_CHOICES, default=DEFAULT_VIDEO,
                   help=f"frames as mp4 (h264, av1; default {DEFAULT_VIDEO}) or as lossless PNG in the Parquet rows "
                        "(images); depth is always lossless 16-bit PNG in the rows")
    p.add_argument("--cameras", nargs="+", metavar="CAM", help="export only these cameras (default: all)")
    p.add_argument("--no-depth", action="store_true", help="leave the depth frames out")
    p.add_argument("--workers", type=int, default=1, help="processes reading episodes in parallel (default 1)")
    add_executor(p)
    add_options(p, workspace="holding splits/ and episodes/", quiet=True)
    p.set_defaults(func=_export_lerobot)
