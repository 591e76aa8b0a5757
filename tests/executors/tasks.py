"""Module-level task functions for the executor tests (workers import them by name)."""

from __future__ import annotations

from pathlib import Path

from ghost_logs.errors import CatalogError


def fails_first(marker: str, value: int) -> int:
    """Raises on its first call (no marker file yet), then returns ``value * 2``."""
    m = Path(marker)
    if not m.exists():
        m.write_text("tried")
        raise RuntimeError("first attempt fails")
    return value * 2


def always_fails(value: int) -> int:
    raise RuntimeError(f"broken input {value}")


def refuses(marker: str) -> int:
    """A user error: counted in ``marker`` (one line a call), never worth a retry."""
    with open(marker, "a") as f:
        f.write("x\n")
    raise CatalogError("bad predicate: what, where, what to do")
