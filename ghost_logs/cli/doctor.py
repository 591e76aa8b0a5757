"""``ghost doctor``: check episodes for bad data; a CI gate.

Exit status: 0 no finding at the ``--fail-on`` severity (default ``error``); 1 some; 2 a usage error.
"""

from __future__ import annotations

import argparse
import sys

from ghost_logs.cli.common import add_format, add_workspace, existing_workspace, print_frame
from ghost_logs.doctor.config import CHECK_GROUPS, DoctorConfig
from ghost_logs.doctor.report import REPORT_FORMATS, findings_frame, format_report
from ghost_logs.workspace import Workspace

EXIT_FINDINGS = 1


def _doctor(args: argparse.Namespace) -> int:
    ws = Workspace.of(args.workspace)  # a remote one: its episodes are listed in the bucket, no index needed
    paths = args.episodes or [str(ws.episodes_location if ws.remote else Workspace(existing_workspace(args.workspace)).episodes_dir)]
    groups = None if args.checks is None else [g for item in args.checks for g in item.split(",") if g]
    from ghost_logs.doctor.run import doctor  # reads episodes: cv2 and mcap, imported when run

    config = DoctorConfig()
    report = doctor(paths, config, groups)
    if args.format in REPORT_FORMATS:  # the doctor's own layouts: a findings list, JSON with counts, SARIF
        sys.stdout.write(format_report(report, args.format) + "\n")
    else:
        print_frame(findings_frame(report), args.format, wide=args.wide)
    if args.fix == "trim":
        from ghost_logs.doctor.trim import trim_idle

        for path in dict.fromkeys(f.path for f in report.findings if f.rule == "ROB005"):
            out = trim_idle(path, config)
            if out is not None:
                print(f"ghost doctor: wrote the trimmed copy {out}", file=sys.stderr)
    return EXIT_FINDINGS if report.fails(args.fail_on) else 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "doctor", help="check episodes for bad data (time, calibration, tracking, robot, frames, sub-goals, stats)",
        description="Check episodes for data that would quietly break training; exits 1 when a finding at "
                    "--fail-on severity is raised. Rule IDs and thresholds: docs/doctor.md.")
    p.add_argument("episodes", nargs="*", metavar="EPISODE",
                   help=".mcap files or folders, or URLs of objects or prefixes (default: the workspace's episodes/)")
    add_workspace(p)
    p.add_argument("--checks", action="append", metavar="GROUP[,GROUP...]",
                   help=f"check groups, comma separated or repeated, from {', '.join(CHECK_GROUPS)} "
                        "(default: all but frames, which decodes every image)")
    add_format(p, extra=("sarif",))  # table: findings with their fix; json: with counts; sarif: for CI scanners
    p.add_argument("--fail-on", choices=("warn", "error"), default="error",
                   help="exit 1 when a finding of this severity or worse is raised (default: error)")
    p.add_argument("--fix", choices=("trim",),
                   help="trim: write a copy without the idle head and tail (ROB005) beside each such episode, "
                        "as a new episode (the original is kept)")
    p.set_defaults(func=_doctor)
