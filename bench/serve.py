"""Start ``ghost dashboard`` on a free localhost port, and stop it afterwards (the browser benchmark
and the dashboard tests)."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]  # the folder holding the packages


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def dashboard(ws: Path, *extra: str, log: Path | None = None, timeout_s: float = 90,
              repo: Path = REPO) -> Iterator[tuple[subprocess.Popen, int]]:
    """``ghost dashboard -w ws --port P`` of the checkout ``repo`` (this one by default) as a child
    process (run from ``repo``: ``python -m`` puts the working folder first on the path); yields it
    with P once it answers its health check."""
    port = free_port()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(repo), os.environ.get("PYTHONPATH", "")])}
    out = open(log, "wb") if log else subprocess.DEVNULL  # noqa: SIM115 - closed below
    proc = subprocess.Popen([sys.executable, "-m", "ghost_logs.cli.main", "dashboard", "-w", str(ws),
                             "--port", str(port), *extra], stdout=out, stderr=subprocess.STDOUT, env=env, cwd=repo,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"ghost dashboard exited with {proc.returncode}"
                                   + (f": {log.read_text()[-2000:]}" if log else ""))
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/_stcore/health", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"ghost dashboard did not answer on port {port} within {timeout_s} s")
            time.sleep(0.3)
        yield proc, port
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if log:
            out.close()
