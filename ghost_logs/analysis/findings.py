"""`ghost doctor`'s findings for the dashboard: one episode's findings, and the Episodes page's
facet by findings (worst severity, quality score, keep/drop by severity and rule).

The rows come from the catalog's ``findings`` and ``episode_quality`` tables, which ``ghost index``
fills (docs/doctor.md); an episode indexed before them, or without findings, has no rows.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import polars as pl

from ghost_logs.catalog.catalog import Catalog
from ghost_logs.errors import CatalogError

SEVERITIES = ("error", "warn", "info")  # worst first
_RANK = {s: i for i, s in enumerate(SEVERITIES)}
FINDING_COLUMNS = ["rule", "severity", "first_step", "last_step", "value", "expected", "message", "fix"]


def episode_findings(catalog: Catalog, episode_id: str) -> pl.DataFrame:
    """The findings of one episode, worst severity first, then by first step (NULL: the whole episode)."""
    df = catalog.query("findings", "episode_id = $id", {"id": episode_id}, columns=FINDING_COLUMNS)
    return df.with_columns(pl.col("severity").replace_strict(_RANK, default=len(SEVERITIES)).alias("_rank")) \
        .sort(["_rank", "first_step", "rule"], nulls_last=False).drop("_rank")


@dataclass
class FindingsFilter:
    """Keep episodes with (``having=True``) or without (``having=False``) a finding whose severity is
    in ``severities`` and whose rule is in ``rules`` (an empty list: any). Nothing chosen: no filter."""

    severities: list[str] = field(default_factory=list)
    rules: list[str] = field(default_factory=list)
    having: bool = True

    def __post_init__(self) -> None:
        bad = [s for s in self.severities if s not in SEVERITIES]
        if bad:
            raise CatalogError(f"unknown severity {bad[0]!r}; severities are {', '.join(SEVERITIES)}")

    @property
    def active(self) -> bool:
        return bool(self.severities or self.rules)


def episode_quality(catalog: Catalog) -> pl.DataFrame:
    """Per episode with findings rows or a quality row: ``episode_id``, ``worst_severity`` (None when
    clean), ``quality_score``, ``num_errors``, ``num_warnings``, ``num_info``, ``rules`` (sorted list)."""
    q = catalog.query("episode_quality", columns=["episode_id", "quality_score", "num_errors", "num_warnings",
                                                  "num_info"])
    f = catalog.query("findings", columns=["episode_id", "rule", "severity"])
    per = f.with_columns(pl.col("severity").replace_strict(_RANK, default=len(SEVERITIES)).alias("rank")) \
        .group_by("episode_id").agg(pl.col("rank").min(), pl.col("rule").unique().sort().alias("rules"))
    worst = pl.col("rank").replace_strict(dict(enumerate(SEVERITIES)), default=None, return_dtype=pl.Utf8)
    return q.join(per, on="episode_id", how="full", coalesce=True).with_columns(
        worst.alias("worst_severity"), pl.col("rules").fill_null(pl.lit([], pl.List(pl.Utf8)))).drop("rank")


def with_findings(table: pl.DataFrame, quality: pl.DataFrame, findings: pl.DataFrame,
                  flt: FindingsFilter | None = None) -> pl.DataFrame:
    """An episode table (with ``episode_id``) joined to :func:`episode_quality` and filtered by ``flt``
    over the ``findings`` rows (``episode_id``, ``rule``, ``severity``)."""
    out = table.join(quality.select("episode_id", "worst_severity", "quality_score", "rules"), on="episode_id",
                     how="left")
    if flt is None or not flt.active:
        return out
    hit = findings
    if flt.severities:
        hit = hit.filter(pl.col("severity").is_in(flt.severities))
    if flt.rules:
        hit = hit.filter(pl.col("rule").is_in(flt.rules))
    ids = hit["episode_id"].unique()
    keep = pl.col("episode_id").is_in(ids.implode())
    return out.filter(keep if flt.having else ~keep | pl.col("episode_id").is_null())


def severity_counts(table: pl.DataFrame) -> pl.DataFrame:
    """``worst severity``/``count`` of a :func:`with_findings` table, worst first; ``clean`` for none."""
    col = table["worst_severity"].fill_null("clean") if "worst_severity" in table.columns else pl.Series([], dtype=pl.Utf8)
    order = {s: i for i, s in enumerate((*SEVERITIES, "clean"))}
    df = pl.DataFrame({"worst severity": col}).group_by("worst severity").len("count")
    return df.sort(pl.col("worst severity").replace_strict(order, default=len(order))).select("worst severity", "count")


def rule_ids(findings: pl.DataFrame) -> list[str]:
    """The distinct rule IDs of ``findings`` (the facet's options), sorted."""
    return sorted(set(findings["rule"].to_list()))
