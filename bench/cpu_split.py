"""CPU time spent inside chosen callables during one block: the per-stage profile a short bench
row carries in its note. Each callable is wrapped for the block and restored after it."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from typing import Any


@contextlib.contextmanager
def cpu_inside(targets: list[tuple[Any, str, str]]) -> Iterator[dict[str, float]]:
    """``targets``: ``(owner, attribute, key)``; yields ``{key: CPU seconds}`` that fills while the
    block runs (several targets may share a key). Nested calls of two targets count in both."""
    cpu = dict.fromkeys((key for _, _, key in targets), 0.0)
    saved = [(owner, name, getattr(owner, name)) for owner, name, _ in targets]

    def timer(fn: Callable[..., Any], key: str) -> Callable[..., Any]:
        def timed(*a: Any, **kw: Any) -> Any:
            c0 = time.process_time()
            try:
                return fn(*a, **kw)
            finally:
                cpu[key] += time.process_time() - c0
        return timed

    for (owner, name, key), (_, _, fn) in zip(targets, saved, strict=True):
        setattr(owner, name, timer(fn, key))
    try:
        yield cpu
    finally:
        for owner, name, fn in saved:
            setattr(owner, name, fn)
