"""Every ``ghost`` command as its argparse parser, plugged-in groups included; and ``ghost`` run as
a user runs it, through the installed console entry point in a subprocess."""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from importlib.metadata import entry_points
from pathlib import Path

from ghost_logs.cli.main import build_parser

Command = tuple[str, ...]


def walk(parser: argparse.ArgumentParser, path: Command = ()) -> Iterator[tuple[Command, argparse.ArgumentParser]]:
    """``(("episodes", "rm"), parser)`` for every parser under ``parser``, the root included."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from walk(sub, (*path, name))


def commands() -> dict[Command, argparse.ArgumentParser]:
    """The runnable commands (parsers with a handler), built now: defaults read the environment now."""
    return {path: p for path, p in walk(build_parser()) if path and p.get_default("func") is not None}


def plugin_groups() -> list[str]:
    """The names of the command groups plugged in through the ``ghost.commands`` entry points."""
    return sorted(ep.name for ep in entry_points(group="ghost.commands"))


def option(p: argparse.ArgumentParser, dest: str) -> argparse.Action | None:
    return next((a for a in p._actions if a.dest == dest and a.option_strings), None)


def ghost_script() -> str:
    """The installed ``ghost`` script beside this interpreter (the console entry point)."""
    script = shutil.which("ghost", path=str(Path(sys.executable).parent)) or shutil.which("ghost")
    assert script, "the ghost entry point is not installed"
    return script


def default_sigint() -> None:
    """``preexec_fn`` of a child sent a real Ctrl-C: SIGINT back to its default disposition, so Python
    in the child raises KeyboardInterrupt on it even when the test run itself ignores SIGINT (a
    background or ``nohup`` job starts so, and children inherit an ignored signal)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def ghost_env(**extra: str) -> dict[str, str]:
    """The environment with this checkout first on the path (its code wins over an installed copy)."""
    repo = str(Path(__file__).resolve().parents[2])
    return {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
            "PYTHONPATH": os.pathsep.join([repo, *filter(None, [os.environ.get("PYTHONPATH")])]), **extra}


def run_ghost(*args: str, cwd: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([ghost_script(), *args], cwd=cwd, env=env or ghost_env(), capture_output=True, text=True,
                          timeout=300)
