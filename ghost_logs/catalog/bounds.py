"""Bounds on untrusted queries, so that no predicate can stall the platform.

Two kinds, because DuckDB can stop some work and not other work:

* **Run-time bounds** (:class:`QueryLimits`), set on every sandboxed connection: ``memory_limit``
  and ``threads`` for DuckDB's operators (scans, joins, sorts, aggregates), a wall-clock deadline
  at which the connection is interrupted, and a cap on returned rows.
* **Static bounds** (:func:`check_expression_size`), checked before a predicate runs: DuckDB
  evaluates a scalar function for a whole vector (2,048 rows) without looking at interrupts or
  its memory limit, so ``list_sum(range(200000000))`` would allocate 1.6 GB per row and ignore
  the deadline. List and string generators therefore take constant sizes up to
  :data:`MAX_GENERATED`, functions that multiply their input's size may not be nested more than
  :data:`MAX_GROWTH_NESTING` deep, and format strings may not ask for huge widths.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from ghost_logs.errors import QueryError

MAX_GENERATED = 10_000   # elements (or characters) a generator in a predicate may produce
MAX_GROWTH_NESTING = 2   # e.g. replace(replace(x, ...), ...) is fine, three deep is refused

# name -> which arguments give the size (None: all of them, as in range(a, b, step))
_GENERATORS: dict[str, tuple[int, ...] | None] = {
    "range": None, "generate_series": None, "repeat": (1,), "lpad": (1,), "rpad": (1,),
    "list_resize": (1,), "array_resize": (1,),
}
# Functions whose output can be a multiple of their input's size.
_GROWING = frozenset({"replace", "regexp_replace", "repeat", "lpad", "rpad", "list_resize", "array_resize",
                      "range", "generate_series", "printf", "format", "list_transform", "apply", "array_apply"})
_FORMATTING = frozenset({"printf", "format"})
_WIDE_FORMAT = re.compile(r"\d{5,}")


@dataclass(frozen=True)
class QueryLimits:
    """Run-time bounds of every untrusted query (and of every catalog read).

    ``timeout_s`` wall-clock seconds before the query is interrupted; ``memory_limit`` DuckDB's
    per-connection limit (e.g. ``"1GB"``); ``threads`` DuckDB worker threads per connection;
    ``max_rows`` rows a query may return (pass ``limit=`` to take fewer on purpose).
    """

    timeout_s: float = 5.0
    memory_limit: str = "1GB"
    threads: int = 2
    max_rows: int = 2_000_000

    def __post_init__(self) -> None:
        if not self.timeout_s > 0:
            raise QueryError(f"QueryLimits.timeout_s must be > 0 seconds, got {self.timeout_s}")
        if not re.fullmatch(r"\d+(\.\d+)?\s*(KB|MB|GB|TB|KiB|MiB|GiB|TiB)", self.memory_limit.strip()):
            raise QueryError(f"QueryLimits.memory_limit must look like '512MB' or '2GB', got {self.memory_limit!r}")
        if self.threads < 1:
            raise QueryError(f"QueryLimits.threads must be >= 1, got {self.threads}")
        if self.max_rows < 1:
            raise QueryError(f"QueryLimits.max_rows must be >= 1, got {self.max_rows}")


def _arguments(node: dict[str, Any]) -> list[dict[str, Any]]:
    args = node.get("arguments")
    if args is not None:
        return [a.get("expression", a) for a in args]
    return list(node.get("children") or [])


def _int_constant(node: dict[str, Any]) -> int | None:
    if node.get("class") != "CONSTANT":
        return None
    lit = node.get("literal") or {}
    text = lit.get("text") if isinstance(lit, dict) else None
    if text is None:
        value = (node.get("value") or {}).get("value")
        text = None if value is None else str(value)
    try:
        return int(str(text))
    except (TypeError, ValueError):
        return None


def _str_constant(node: dict[str, Any]) -> str | None:
    if node.get("class") != "CONSTANT":
        return None
    lit = node.get("literal") or {}
    text = lit.get("text") if isinstance(lit, dict) else None
    return None if text is None else str(text)


def _generated_size(name: str, args: list[dict[str, Any]]) -> int | None:
    """Elements or characters a generator call produces, or None when its size is not constant."""
    which = _GENERATORS[name]
    picked = args if which is None else [args[i] for i in which if i < len(args)]
    values = [_int_constant(a) for a in picked]
    if not picked or any(v is None for v in values):
        return None
    if which is not None:
        return max(values)  # type: ignore[type-var]
    start, stop, step = (0, values[0], 1) if len(values) == 1 else (values[0], values[1], values[2] if len(values) > 2 else 1)
    if step == 0:
        return 0
    return max(0, (stop - start) // step + (1 if name == "generate_series" else 0))  # type: ignore[operator]


def walk_nodes(node: Any) -> Iterator[dict[str, Any]]:
    """Every dict node of a DuckDB ``json_serialize_sql`` tree, depth first."""
    if isinstance(node, dict):
        yield node
        for v in node.values():
            yield from walk_nodes(v)
    elif isinstance(node, list):
        for v in node:
            yield from walk_nodes(v)


def _functions(node: Any) -> Iterator[dict[str, Any]]:
    return (n for n in walk_nodes(node) if n.get("class") == "FUNCTION")


def _growth_depth(node: Any) -> int:
    if isinstance(node, list):
        return max((_growth_depth(v) for v in node), default=0)
    if not isinstance(node, dict):
        return 0
    inner = max((_growth_depth(v) for v in node.values()), default=0)
    grows = node.get("class") == "FUNCTION" and str(node.get("function_name", "")).lower() in _GROWING
    return inner + (1 if grows else 0)


def check_expression_size(expr: str, where: Any) -> None:
    """Refuse scalar expressions whose cost DuckDB's run-time bounds cannot stop (module docstring)."""
    for fn in _functions(where):
        name = str(fn.get("function_name", "")).lower()
        args = _arguments(fn)
        if name in _GENERATORS:
            size = _generated_size(name, args)
            if size is None:
                raise QueryError(f"predicate {expr!r}: {name}() takes constant sizes in a predicate (bound: "
                                 f"{MAX_GENERATED} elements); a size computed per row cannot be bounded")
            if size > MAX_GENERATED:
                raise QueryError(f"predicate {expr!r}: {name}() would build {size} elements; the bound for a "
                                 f"generator in a predicate is {MAX_GENERATED}")
        if name in _FORMATTING:
            fmt = _str_constant(args[0]) if args else None
            if fmt is None or _WIDE_FORMAT.search(fmt):
                raise QueryError(f"predicate {expr!r}: {name}() takes a constant format without widths of "
                                 "5 digits or more in a predicate")
    if _growth_depth(where) > MAX_GROWTH_NESTING:
        raise QueryError(f"predicate {expr!r}: functions that multiply their input's size (replace, repeat, "
                         f"lpad, ...) may be nested at most {MAX_GROWTH_NESTING} deep in a predicate")
