"""``ghost logs info|check|recover``.

Exit status of ``info``, ``check`` and ``recover``: 0 ok; 1 a file was refused (invalid, damaged,
nothing to recover); 2 a usage error; 3 the command crashed (a bug: reported on one line, never a
traceback, and ``check`` still checks the remaining files).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

from ghost_logs import storage
from ghost_logs.cli.common import add_options
from ghost_logs.errors import LogFormatError
from ghost_logs.log.check import check_file
from ghost_logs.log.info import episode_info, format_info
from ghost_logs.log.recover import ORIGINAL_SUFFIX, recover
from ghost_logs.workspace import RRD_SUFFIX, Workspace, find_episode_urls, rrd_path

EXIT_INVALID, EXIT_CRASH = 1, 3


def _crash_line(what: str, exc: BaseException) -> str:
    return f"ghost: internal error while {what}: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"


def _guarded(what: str, func: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """A refused file exits 1 with its reason, a crash exits 3; both on one line."""
    def run(args: argparse.Namespace) -> int:
        try:
            return func(args)
        except LogFormatError as exc:
            print(f"ghost: error: {exc}", file=sys.stderr)
            return EXIT_INVALID
        except (KeyboardInterrupt, BrokenPipeError, OSError):
            raise  # the CLI's own one-line handling
        except Exception as exc:  # noqa: BLE001 - a bug must still be one line and a distinct status
            print(_crash_line(what, exc), file=sys.stderr)
            return EXIT_CRASH
    return run


def _info(args: argparse.Namespace) -> int:
    info = episode_info(args.file)
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0


def _episode_files(paths: list[str]) -> list[str]:
    """Files as given; a folder stands for every ``.mcap`` under it (recursively)."""
    out: list[str] = []
    for text in paths:
        if storage.is_url(text):  # an object, or a prefix standing for every .mcap under it
            out += [text] if text.endswith(".mcap") else find_episode_urls(text)
            continue
        p = Path(text)
        if p.is_dir():
            found = sorted(str(q) for q in p.rglob("*.mcap") if q.is_file())
            if not found:
                raise LogFormatError(f"{p}: folder holds no .mcap episode files")
            out += found
        else:
            out.append(str(p))
    return out


def _check(args: argparse.Namespace) -> int:
    bad = crashed = 0
    files = _episode_files(args.files)
    for path in files:
        try:
            problems = check_file(path, deep=args.deep)
        except (KeyboardInterrupt, BrokenPipeError):
            raise
        except Exception as exc:  # noqa: BLE001 - report it and go on with the other files
            crashed += 1
            print(f"{path}: {_crash_line('checking it', exc)}")
            continue
        if problems:
            bad += 1
            for p in problems:
                print(f"{path}: INVALID: {p}" if not p.startswith(str(path)) else f"INVALID: {p}")
        elif not args.quiet:
            print(f"{path}: ok")
    if bad:
        print(f"{bad} of {len(files)} files invalid", file=sys.stderr)
    if crashed:
        print(f"{crashed} of {len(files)} files could not be checked (internal error)", file=sys.stderr)
    return EXIT_CRASH if crashed else EXIT_INVALID if bad else 0


def _recover(args: argparse.Namespace) -> int:
    for where in (args.input, args.output):
        if storage.is_url(where):  # writers upload only closed episodes: an unclosed one is a local file
            raise LogFormatError(f"{where}: recover works on local files; download the object, recover it "
                                 "locally, then upload the result (or record it again)")
    n = recover(args.input, args.output, overwrite=args.overwrite, set_aside=not args.keep_original)
    print(f"recovered {n} complete steps into {args.output} (status: incomplete)")
    if not args.keep_original:
        print(f"the original is kept as {args.input}{ORIGINAL_SUFFIX}; delete it once you trust the recovered file")
    return 0


def view_output(episode: str, rrd: str | None) -> storage.Location:
    """Where ``ghost logs view`` may write: a ``.rrd`` path in an existing folder, never the input;
    for a remote episode without ``--rrd``, the object beside it (a URL ``--rrd`` is taken as is)."""
    src = storage.location(episode)
    out = storage.location(rrd) if rrd else rrd_path(src)
    if not storage.name_of(out).endswith(RRD_SUFFIX):
        raise LogFormatError(f"--rrd {out}: a Rerun recording must end in .rrd (this command never writes over "
                             "an episode or any other file type)")
    if isinstance(out, str):
        return out
    if isinstance(src, Path) and out.exists() and src.exists() and out.resolve() == src.resolve():
        raise LogFormatError(f"--rrd {out} is the input episode itself; choose another output path")
    if not out.parent.is_dir():
        raise LogFormatError(f"--rrd {out}: folder {out.parent} does not exist; create it first")
    return out


def _view(args: argparse.Namespace) -> int:
    from ghost_logs.analysis.episode_view import sidecar_annotations
    from ghost_logs.log.rerun_view import export_rrd

    out = view_output(args.file, args.rrd)

    def build(local: Path) -> None:
        export_rrd(args.file, local, images=not args.no_images, every=args.every,
                   annotations=sidecar_annotations(args.file))

    if isinstance(out, str):  # written locally, uploaded whole (a failed upload keeps the local file)
        storage.build_and_publish(out, build)
    else:
        build(out)
    print(f"wrote {out}; open it with `rerun {out}`" if isinstance(out, Path) else
          f"wrote {out}; download it and open it with `rerun FILE`")
    return 0


def _synth(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ghost_logs.testing.episodes import write_synthetic_episode

    out = Workspace.of(args.workspace).episodes_dir
    for i in tqdm(range(args.episodes), desc="synthetic episodes", unit="ep", disable=args.quiet or None):
        seed = args.seed + i
        path = write_synthetic_episode(out / f"synthetic-{seed:05d}.mcap", num_steps=args.steps, seed=seed,
                                       success=i % 4 != 3)
        tqdm.write(str(path))
    return 0


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {n}")
    return n


def register(sub: argparse._SubParsersAction) -> None:
    logs = sub.add_parser("logs", help="inspect, validate and repair episode files")
    lsub = logs.add_subparsers(dest="logs_command", metavar="COMMAND", required=True)

    p = lsub.add_parser("info", help="topics, counts, duration, cameras and the episode record of a file")
    p.add_argument("file", help="an episode .mcap")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=_guarded("reading the file", _info))

    p = lsub.add_parser("check", help="validate episode files; exit 1 if any is invalid")
    p.add_argument("files", nargs="+", metavar="PATH", help="episode .mcap files, or folders (every .mcap under them)")
    p.add_argument("--deep", action="store_true", help="decode every image, not only the first of each stream")
    add_options(p, quiet=True)
    p.set_defaults(func=_guarded("checking", _check))

    p = lsub.add_parser("recover", help="rebuild a valid (incomplete) episode from a file whose writer died")
    p.add_argument("input", help="the damaged .mcap (its bytes are never modified)")
    p.add_argument("output", help="where to write the recovered episode")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.add_argument("--keep-original", action="store_true",
                   help="leave INPUT where it is (default: rename it to INPUT.orig so the catalog does not "
                        "list it beside its recovered copy)")
    p.set_defaults(func=_guarded("recovering", _recover))

    p = lsub.add_parser("view", help="export an episode to a Rerun recording (.rrd) for 3D replay")
    p.add_argument("file", help="an episode .mcap (only read)")
    p.add_argument("--rrd", help="output .rrd path in an existing folder (default: FILE with .rrd suffix)")
    p.add_argument("--no-images", action="store_true", help="keypoints, sub-goals and cameras only")
    p.add_argument("--every", type=_positive_int, default=1, help="log every N-th step (N >= 1, default 1)")
    p.set_defaults(func=_view)

    p = lsub.add_parser("synth", help="write small synthetic episodes (try the tools without a simulator)")
    add_options(p, workspace="; episodes go to WORKSPACE/episodes/", quiet=True)
    p.add_argument("--episodes", type=_positive_int, default=3, help="how many episodes (default 3)")
    p.add_argument("--steps", type=_positive_int, default=45, help="steps per episode (default 45)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode; the next ones count up")
    p.set_defaults(func=_synth)
