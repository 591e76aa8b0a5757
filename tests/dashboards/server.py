"""``ghost dashboard`` for a test (:mod:`bench.serve`, shared with the browser benchmark), and the
sockets its process tree listens on."""

from __future__ import annotations

import subprocess

from bench.serve import dashboard, free_port

__all__ = ["dashboard", "free_port", "listening_addresses"]


def listening_addresses(proc: subprocess.Popen) -> set[tuple[str, int]]:
    """(ip, port) of every TCP socket the process tree listens on."""
    import psutil

    procs = [psutil.Process(proc.pid), *psutil.Process(proc.pid).children(recursive=True)]
    out = set()
    for p in procs:
        for c in p.net_connections(kind="tcp"):
            if c.status == psutil.CONN_LISTEN:
                out.add((c.laddr.ip, c.laddr.port))
    return out
