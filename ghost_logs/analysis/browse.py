"""Browsing the catalog: facet filters with counts, split previews and split summaries.

The dashboard's Episodes and Splits pages call these; the predicates built here use only trusted
column names and bound parameters, and a user's predicate goes through the same sandbox and
checks as :func:`ghost_logs.catalog.splits.create_split`.
"""

from __future__ import annotations

import datetime as _dt
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import polars as pl

from ghost_logs.catalog.catalog import Catalog
from ghost_logs.catalog.query import check_predicate
from ghost_logs.catalog.splits import list_splits, load_split
from ghost_logs.errors import CatalogError
from ghost_logs.workspace import Workspace

# Facets of the episode table; ``outcome`` is derived from ``success`` (success / failure / unknown).
FACETS = ("task", "kind", "embodiment", "source", "status", "outcome", "variant", "policy")
TABLE_COLUMNS = ["episode_id", "path", "status", "reason", "kind", "embodiment", "task", "variant", "source",
                 "policy", "checkpoint", "success", "steps_completed", "steps_total", "failure_reason", "num_steps",
                 "duration_s", "recorded_at", "num_subgoals", "num_outcomes", "num_goal_predictions", "cameras"]
_OUTCOME_SQL = "CASE WHEN success THEN 'success' WHEN NOT success THEN 'failure' ELSE 'unknown' END"
PREVIEW_BY = ("task", "kind", "embodiment")


def _with_outcome(df: pl.DataFrame) -> pl.DataFrame:
    return df.with_columns(
        pl.when(pl.col("success")).then(pl.lit("success")).when(~pl.col("success")).then(pl.lit("failure"))
        .otherwise(pl.lit("unknown")).alias("outcome")
    )


@dataclass
class EpisodeFilter:
    """What the user picked: ``values`` per facet (empty = any), step range, recording date range."""

    values: dict[str, list[str]] = field(default_factory=dict)
    min_steps: int | None = None
    max_steps: int | None = None
    date_from: _dt.date | None = None
    date_to: _dt.date | None = None

    def predicate(self) -> tuple[str | None, dict[str, Any]]:
        """One SQL predicate over ``episodes`` with bound parameters (column names are FACETS only)."""
        parts, params = [], {}
        for facet, chosen in self.values.items():
            if facet not in FACETS:
                raise CatalogError(f"unknown facet {facet!r}; facets are {', '.join(FACETS)}")
            if chosen:
                col = _OUTCOME_SQL if facet == "outcome" else f"coalesce({facet}, '')"
                parts.append(f"list_contains(${facet}, {col})")
                params[facet] = [str(v) for v in chosen]
        if self.min_steps is not None:
            parts.append("num_steps >= $min_steps")
            params["min_steps"] = int(self.min_steps)
        if self.max_steps is not None:
            parts.append("num_steps <= $max_steps")
            params["max_steps"] = int(self.max_steps)
        if self.date_from is not None:  # recorded_at is ISO 8601, so text order is time order
            parts.append("recorded_at >= $date_from")
            params["date_from"] = self.date_from.isoformat()
        if self.date_to is not None:
            parts.append("recorded_at < $date_to")
            params["date_to"] = (self.date_to + _dt.timedelta(days=1)).isoformat()
        return (" AND ".join(parts) or None), params


def episode_table(catalog: Catalog, flt: EpisodeFilter | None = None, *, limit: int | None = None) -> pl.DataFrame:
    """Episodes matching ``flt`` (all when None), with the derived ``outcome`` column."""
    where, params = (flt or EpisodeFilter()).predicate()
    return _with_outcome(catalog.episodes(where, params or None, columns=TABLE_COLUMNS, limit=limit))


def facet_counts(df: pl.DataFrame, facets: Sequence[str] = FACETS) -> dict[str, pl.DataFrame]:
    """``value``/``count`` per facet of an episode table, most frequent first."""
    out = {}
    for f in facets:
        col = df[f].fill_null("") if f in df.columns else pl.Series(f, [], pl.Utf8)
        out[f] = pl.DataFrame({"value": col}).group_by("value").len("count").sort(["count", "value"],
                                                                                  descending=[True, False])
    return out


def facet_values(catalog: Catalog) -> dict[str, list[str]]:
    """Every value each facet takes in the catalog (the filter's options)."""
    df = _with_outcome(catalog.episodes(columns=[f for f in FACETS if f != "outcome"] + ["success"]))
    return {f: sorted(v for v in df[f].fill_null("").unique().to_list()) for f in FACETS}


# --------------------------------------------------------------------------- splits
@dataclass
class SplitPreview:
    """What a predicate matches: all episodes (any status) and the ``ok`` ones a split would take."""

    where: str
    matched: int
    ok: int
    counts: dict[str, pl.DataFrame]   # per PREVIEW_BY column: value, count (ok episodes)
    status_counts: pl.DataFrame       # status, count (all matched)
    rows: pl.DataFrame                # first ``limit`` ok episodes


def preview_split(catalog: Catalog, where: str, params: Mapping[str, Any] | None = None, *,
                  limit: int = 20) -> SplitPreview:
    """Live counts of a split predicate, checked and run exactly as ``create_split`` would.

    Raises :class:`~ghost_logs.errors.QueryError` (one line) for a refused or invalid predicate.
    """
    where = (where or "").strip()
    if where:
        check_predicate(where, "episodes")  # alone first, as create_split does
    df = catalog.episodes(where or None, params or None,
                          columns=["episode_id", "path", "status", "task", "kind", "embodiment", "variant", "success",
                                   "num_steps", "policy"])
    ok = df.filter(pl.col("status") == "ok")
    counts = {c: ok.group_by(c).len("count").sort(["count", c], descending=[True, False]) for c in PREVIEW_BY}
    status = df.group_by("status").len("count").sort("status")
    return SplitPreview(where, df.height, ok.height, counts, status, ok.head(limit))


def split_summaries(workspace: str | os.PathLike[str] | Workspace) -> pl.DataFrame:
    """One row per split file: name, created_at, predicate, seed, val_frac, stratify, total, train, val;
    an unreadable split file is listed with its error in ``problem``."""
    rows = []
    for name in list_splits(workspace):
        try:
            d = load_split(workspace, name).header
            c = d.get("counts", {})
            rows.append({"name": name, "created_at": d.get("created_at", ""), "predicate": d.get("predicate", ""),
                         "seed": d.get("seed"), "val_frac": d.get("val_frac"), "stratify": d.get("stratify") or "",
                         "total": c.get("total"), "train": c.get("train"), "val": c.get("val"), "problem": ""})
        except CatalogError as exc:
            rows.append({"name": name, "created_at": "", "predicate": "", "seed": None, "val_frac": None,
                         "stratify": "", "total": None, "train": None, "val": None, "problem": str(exc)})
    schema = {"name": pl.Utf8, "created_at": pl.Utf8, "predicate": pl.Utf8, "seed": pl.Int64, "val_frac": pl.Float64,
              "stratify": pl.Utf8, "total": pl.Int64, "train": pl.Int64, "val": pl.Int64, "problem": pl.Utf8}
    return pl.DataFrame(rows, schema=schema, orient="row")


# --------------------------------------------------------------------------- runs
_STEP_COLUMNS = ("step", "global_step", "iteration", "epoch")


def run_config(row: Mapping[str, Any]) -> dict[str, Any]:
    """A ``runs`` row's ``config_json`` as a dict (``{"unreadable": text}`` when it is not JSON)."""
    import json

    text = row.get("config_json") or "{}"
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        return {"unreadable": text}
    return value if isinstance(value, dict) else {"config": value}


def run_evaluations(rows: Sequence[Mapping[str, Any]]) -> pl.DataFrame:
    """The offline evaluations kept in runs' ``config.json`` (``evaluations.<kind>.<split/part@step>``,
    written by ``ghost eval-actions``), one row per (run, kind, key, metric) with a numeric value."""
    import polars as pl

    out = []
    for row in rows:
        evals = run_config(row).get("evaluations")
        for kind, by_key in (evals.items() if isinstance(evals, dict) else []):
            for key, result in (by_key.items() if isinstance(by_key, dict) else []):
                for metric, value in (result.items() if isinstance(result, dict) else []):
                    if isinstance(value, int | float) and not isinstance(value, bool):
                        out.append({"run_id": row.get("run_id"), "evaluation": kind, "on": key,
                                    "metric": metric, "value": float(value)})
    schema = {"run_id": pl.Utf8, "evaluation": pl.Utf8, "on": pl.Utf8, "metric": pl.Utf8, "value": pl.Float64}
    return pl.DataFrame(out, schema=schema)


def run_metrics(workspace: str | os.PathLike[str] | Workspace, run_ids: Sequence[str]) -> pl.DataFrame:
    """Training curves of runs in long form: ``run_id``, ``metric``, ``step``, ``value``, ``problem``.

    Reads ``<workspace>/runs/<run-id>/metrics.parquet`` (one row per logged step, a step column and
    one numeric column per metric). A run whose file is missing or unreadable gets one row whose
    ``problem`` says so, instead of an error for the whole comparison.
    """
    ws = Workspace.of(workspace)
    schema = {"run_id": pl.Utf8, "metric": pl.Utf8, "step": pl.Int64, "value": pl.Float64, "problem": pl.Utf8}
    parts = []
    for rid in run_ids:
        path = ws.run(rid).metrics_path
        try:
            df = pl.read_parquet(path)
        except (OSError, pl.exceptions.PolarsError) as exc:
            parts.append(pl.DataFrame([{"run_id": rid, "metric": None, "step": None, "value": None,
                                        "problem": f"{path}: no readable metrics ({type(exc).__name__})"}],
                                      schema=schema, orient="row"))
            continue
        step = next((c for c in _STEP_COLUMNS if c in df.columns), None)
        if step is None:
            df = df.with_row_index("step")
            step = "step"
        numeric = [c for c, t in df.schema.items() if c != step and t.is_numeric()]
        long = df.select(pl.col(step).cast(pl.Int64).alias("step"), *numeric).unpivot(
            numeric, index="step", variable_name="metric", value_name="value")
        parts.append(long.with_columns(pl.lit(rid).alias("run_id"), pl.lit(None, pl.Utf8).alias("problem"))
                     .select(list(schema)).cast(schema))  # type: ignore[arg-type]
    return pl.concat(parts) if parts else pl.DataFrame(schema=schema)


def _flat(value: Any, prefix: str = "") -> dict[str, Any]:
    """``{"a.b": 1}`` of ``{"a": {"b": 1}}``; lists and scalars are leaves."""
    if isinstance(value, dict) and value:
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: value}


def config_diff(configs: Mapping[str, Mapping[str, Any]]) -> pl.DataFrame:
    """The config keys (dotted paths) whose values differ between runs: ``key`` and one text column
    per run (``–`` where a run lacks the key), sorted by key. Nothing differs: no rows."""
    import json

    flat = {rid: _flat(dict(cfg)) for rid, cfg in configs.items()}
    keys = sorted(set().union(*(f.keys() for f in flat.values()))) if flat else []
    rows = []
    for key in keys:
        cells = {rid: (json.dumps(f[key], sort_keys=True, default=str) if key in f else "–") for rid, f in flat.items()}
        if len(set(cells.values())) > 1:
            rows.append({"key": key, **cells})
    return pl.DataFrame(rows, schema={"key": pl.Utf8, **{rid: pl.Utf8 for rid in flat}}, orient="row")


# a metric's unit from its name (the trainer's naming: ``*_m``, ``*_deg``, ``lr``, ``samples_per_s``);
# the rest are the methods' own objectives, unitless and comparable only within one method
_UNIT_SUFFIXES = (("_err_m", "m"), ("_m", "m"), ("_deg", "degrees"), ("_per_s", "per second"))


def metric_unit(metric: str) -> str:
    """The unit of a training metric, by its name; ``objective`` for losses and NLLs."""
    if metric == "lr":
        return "learning rate"
    return next((u for suffix, u in _UNIT_SUFFIXES if metric.endswith(suffix)), "objective")


def metric_panels(metrics: pl.DataFrame, methods: dict[str, str]) -> pl.DataFrame:
    """:func:`run_metrics` rows with ``panel``: the chart a row is drawn in — the metric and its unit;
    an objective (loss, NLL) per method too, since ~12 of one method's and ~0.2 of another's on
    one axis flattens the second. ``methods``: run id -> method."""
    units = {m: metric_unit(m) for m in metrics["metric"].drop_nulls().unique().to_list()}
    unit = pl.col("metric").replace_strict(units, default=None, return_dtype=pl.Utf8)
    method = pl.col("run_id").replace_strict(methods, default=None, return_dtype=pl.Utf8).fill_null("?")
    return metrics.with_columns(pl.when(unit == "objective").then(pl.format("{} ({}, {})", "metric", unit, method))
                                .otherwise(pl.format("{} ({})", "metric", unit)).alias("panel"))


def final_values(metrics: pl.DataFrame) -> pl.DataFrame:
    """Per run and metric of :func:`run_metrics`: the last logged ``step`` and its ``value``."""
    m = metrics.drop_nulls("value")
    return m.sort("step").group_by("run_id", "metric", maintain_order=True).last().select(
        "run_id", "metric", "step", "value").sort("metric", "run_id")
