"""``ghost dashboard``: serve the Streamlit app on a workspace (localhost only unless told otherwise)."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

from ghost_logs.cli.common import add_options
from ghost_logs.errors import GhostError
from ghost_logs.workspace import Workspace

APP = Path(__file__).with_name("server.py")  # app.py, served with the frame route
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8501


def server_command(workspace: str | os.PathLike[str] | None = None, *, port: int = DEFAULT_PORT,
                   host: str = DEFAULT_HOST) -> list[str]:
    """The ``streamlit run`` command line that serves the dashboard (headless, no telemetry)."""
    ws = Workspace.of(workspace)
    return [
        sys.executable, "-m", "streamlit", "run", str(APP),
        "--server.address", host, "--server.port", str(int(port)), "--server.headless", "true",
        "--browser.gatherUsageStats", "false", "--server.fileWatcherType", "none",
        "--global.developmentMode", "false", "--client.toolbarMode", "viewer",
        # no full garbage collection after every script run: it holds the GIL for ~70 ms or more
        # (the server's heap of modules and cached views), and the next page's script, or the next
        # slider step, waits behind it — measured, a small page's first text moved 0.5 s later
        "--runner.postScriptGC", "false",
        "--", "--workspace", ws.remote or str(ws.root.resolve()),
    ]


def check_serve_args(workspace: str | os.PathLike[str] | None, port: int) -> Workspace:
    """The workspace to serve; a missing one, or a port that is none, is a :class:`GhostError`."""
    ws = Workspace.of(workspace)
    if ws.remote and not ws.catalog_path.is_file():
        raise GhostError(f"{ws.remote}: no local catalog of this remote workspace yet; run "
                         f"`ghost index --workspace {ws.remote}` first")
    if not ws.root.is_dir():
        raise GhostError(f"workspace {ws.root} does not exist; pass -w WORKSPACE (a folder with catalog.duckdb, "
                         "made by `ghost index`)")
    if not 0 < int(port) < 65536:
        raise GhostError(f"--port {port} is not a TCP port (1..65535)")
    return ws


def serve(workspace: str | os.PathLike[str] | None = None, *, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST,
          wait: bool = True) -> subprocess.Popen | int:
    """Serve the dashboard; blocks until it stops (``wait``), else returns the server process."""
    ws = check_serve_args(workspace, port)
    env = {**os.environ, "STREAMLIT_BROWSER_GATHER_USAGE_STATS": "false"}
    proc = subprocess.Popen(server_command(ws, port=port, host=host), env=env)
    if not wait:
        return proc
    # Stopping `ghost dashboard` (Ctrl-C, or SIGTERM from a service manager or a test) must stop the
    # server too: a SIGTERM would otherwise end this process and leave streamlit running, orphaned.
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, lambda *_: proc.terminate()) if main_thread else None
    try:
        return proc.wait()
    except KeyboardInterrupt:  # Ctrl-C: the server goes too; the shell's code for an interrupt, not the child's
        proc.terminate()
        proc.wait()
        return 130
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


def _run(args: argparse.Namespace) -> int:
    check_serve_args(args.workspace, args.port)  # a bad argument is an error before any "serving ..." line
    print(f"ghost dashboard: serving {Workspace.of(args.workspace).name} at http://{args.host}:{args.port}"
          + ("" if args.host in ("127.0.0.1", "localhost", "::1") else
             "  (exposed beyond this machine: anyone who reaches it sees every episode and can write splits "
             "and annotations)"), flush=True)
    rc = serve(args.workspace, port=args.port, host=args.host)
    return int(rc) if isinstance(rc, int) else 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dashboard", help="serve the Streamlit dashboard (episodes, splits, failure analysis, runs)")
    add_options(p, workspace="holding catalog.duckdb (made by `ghost index`)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"TCP port to serve on (default {DEFAULT_PORT})")
    p.add_argument("--host", default=DEFAULT_HOST,
                   help="address to bind (default 127.0.0.1, this machine only; 0.0.0.0 exposes every episode and "
                        "split/annotation writes to the network)")
    p.set_defaults(func=_run)
