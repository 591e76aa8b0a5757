"""Bad goal or bad execution? Each failed task step of a rollout with goal predictions, judged against
the **oracle**: the same π_lo checkpoint on the same scene, driven by the simulator's true goals.

Which rollout is whose oracle is read from the episode records alone (no method is named):

- a rollout's checkpoint is ``role=run@step`` parts joined by commas (``hi=a@200,lo=b@200``); its
  π_lo is the ``lo=`` part;
- an oracle rollout's checkpoint has the ``lo=`` part only (π_lo not fed by another level; the goals
  it logs are the simulator's own); a goal-noise oracle also carries ``extra.goal_noise_m`` (> 0);
- the oracle of rollout R is the noise-free oracle rollout with R's task, eval seed (the per-trial
  seed, so the same scene) and π_lo.

The rule, per failed step with a mean goal error ``e`` (m):

1. the oracle succeeded at that step → **bad goal**: same scene, same π_lo, only the goal differed;
2. the oracle failed it too → **bad execution**: a perfect goal did not help;
3. no oracle → **bad goal** when ``e`` exceeds the precision the task needs, else **bad execution**.
   That precision is read from the goal-noise curve when goal-noise oracle rollouts of the task and
   π_lo exist: the largest ``goal_noise_m`` whose success rate is at least ``keep`` (0.8) times the
   noise-free oracle's; otherwise ``bad_goal_m`` (default :data:`~ghost_logs.analysis.stats.BAD_GOAL_M`,
   5 cm). ``goal_noise_m`` is compared with the mean keypoint error as it is recorded.
"""

from __future__ import annotations

import json

import polars as pl

from ghost_logs.analysis.stats import (
    _IN_ROLLOUTS,
    BAD_GOAL_M,
    GROUP_COLUMNS,
    ROLLOUTS,
    goal_errors,
    wilson_ci,
)
from ghost_logs.catalog.catalog import Catalog

KEEP = 0.8  # a noise level "keeps" the task when success stays >= KEEP x the noise-free oracle's


def checkpoint_roles(checkpoint: str | None) -> dict[str, str]:
    """``{"hi": "a@200", "lo": "b@200"}`` of ``"hi=a@200,lo=b@200"``; a part without ``=`` is ignored."""
    out = {}
    for part in (checkpoint or "").split(","):
        role, sep, value = part.strip().partition("=")
        if sep and role:
            out[role] = value
    return out


def rollout_records(catalog: Catalog) -> pl.DataFrame:
    """The ok rollouts with ``lo`` (their π_lo, or ""), ``is_oracle`` and ``goal_noise_m`` (NaN if none)."""
    eps = catalog.episodes(ROLLOUTS, columns=["episode_id", "path", *GROUP_COLUMNS, "seed", "success", "extra_json",
                                              "num_goal_predictions"])
    roles = [checkpoint_roles(c) for c in eps["checkpoint"].to_list()]
    noise = []
    for text in eps["extra_json"].to_list():
        try:
            noise.append(float(json.loads(text or "{}").get("goal_noise_m", "nan")))
        except (TypeError, ValueError):
            noise.append(float("nan"))
    return eps.drop("extra_json").with_columns(
        pl.Series("lo", [r.get("lo", "") for r in roles], pl.Utf8),
        pl.Series("is_oracle", [set(r) == {"lo"} for r in roles], pl.Boolean),
        pl.Series("goal_noise_m", noise, pl.Float64),
    )


def noise_curve(records: pl.DataFrame) -> pl.DataFrame:
    """Success of oracle rollouts per (task, lo, goal_noise_m), the noise-free ones at 0: ``n``,
    ``successes``, ``pct``, ``low_pct``, ``high_pct`` (Wilson)."""
    o = records.filter(pl.col("is_oracle")).with_columns(pl.col("goal_noise_m").fill_nan(0.0))
    rows = []
    for (task, lo, sigma), g in o.group_by("task", "lo", "goal_noise_m", maintain_order=True):
        ci = wilson_ci(int(g["success"].fill_null(False).sum()), g.height)
        rows.append({"task": task, "lo": lo, "goal_noise_m": sigma, "n": ci.n, "successes": ci.successes,
                     "pct": ci.pct, "low_pct": ci.low_pct, "high_pct": ci.high_pct})
    schema = {"task": pl.Utf8, "lo": pl.Utf8, "goal_noise_m": pl.Float64, "n": pl.Int64, "successes": pl.Int64,
              "pct": pl.Float64, "low_pct": pl.Float64, "high_pct": pl.Float64}
    return pl.DataFrame(rows, schema=schema, orient="row").sort("task", "lo", "goal_noise_m")


def required_precision(curve: pl.DataFrame, keep: float = KEEP) -> pl.DataFrame:
    """Per (task, lo) with a noise-free point and at least one noisy one: ``precision_m``, the largest
    noise level whose success is >= ``keep`` x the noise-free success (0 when none is)."""
    rows = []
    for (task, lo), g in curve.group_by("task", "lo", maintain_order=True):
        base = g.filter(pl.col("goal_noise_m") == 0)
        noisy = g.filter(pl.col("goal_noise_m") > 0)
        if base.height == 0 or noisy.height == 0:
            continue
        kept = noisy.filter(pl.col("pct") >= keep * base["pct"][0])
        rows.append({"task": task, "lo": lo, "precision_m": float(kept["goal_noise_m"].max() or 0.0)})
    return pl.DataFrame(rows, schema={"task": pl.Utf8, "lo": pl.Utf8, "precision_m": pl.Float64}, orient="row")


def _oracles(records: pl.DataFrame) -> pl.DataFrame:
    """Each rollout's noise-free oracle (first by episode id when several): oracle_episode_id, oracle_path."""
    o = records.filter(pl.col("is_oracle") & (pl.col("goal_noise_m").fill_nan(0.0) == 0) & (pl.col("lo") != ""))
    o = o.sort("episode_id").unique(["task", "seed", "lo"], keep="first").select(
        "task", "seed", "lo", pl.col("episode_id").alias("oracle_episode_id"), pl.col("path").alias("oracle_path"))
    return records.filter(~pl.col("is_oracle") & (pl.col("lo") != "")).join(o, on=["task", "seed", "lo"]) \
        .select("episode_id", "oracle_episode_id", "oracle_path")


SCHEMA = {"episode_id": pl.Utf8, "path": pl.Utf8, **{c: pl.Utf8 for c in GROUP_COLUMNS}, "seed": pl.Int64,
          "subgoal_index": pl.Int32, "step": pl.Int32, "success": pl.Boolean, "goal_error_m": pl.Float64,
          "precision_m": pl.Float64, "precision_source": pl.Utf8, "oracle_episode_id": pl.Utf8,
          "oracle_path": pl.Utf8, "oracle_step": pl.Int32, "oracle_success": pl.Boolean, "attribution": pl.Utf8}


def attribute(catalog: Catalog, bad_goal_m: float = BAD_GOAL_M, keep: float = KEEP, *,
              errors: pl.DataFrame | None = None) -> pl.DataFrame:
    """One row per (rollout, task step) with an outcome and goal predictions (columns :data:`SCHEMA`):
    the step's mean goal error, the precision it is judged against and where that came from
    (``oracle curve`` | ``default``), the oracle's rollout and its outcome at that step (null when
    there is none), and ``attribution``: ``success`` | ``bad goal`` | ``bad execution`` (module rule)."""
    if not bad_goal_m > 0 or not 0 < keep <= 1:
        raise ValueError(f"attribute: bad_goal_m must be > 0 and keep in (0, 1], got {bad_goal_m}, {keep}")
    errors = goal_errors(catalog) if errors is None else errors
    outs = catalog.outcomes(_IN_ROLLOUTS, columns=["episode_id", "subgoal_index", "step", "success"])
    if errors.height == 0 or outs.height == 0:
        return pl.DataFrame(schema=SCHEMA)
    outs = outs.unique(["episode_id", "subgoal_index"], keep="first", maintain_order=True)
    records = rollout_records(catalog)
    precision = required_precision(noise_curve(records), keep)
    per_step = errors.group_by(["episode_id", "path", *GROUP_COLUMNS, "subgoal_index"]).agg(
        pl.col("mean_error_m").mean().alias("goal_error_m"))
    oracle_outs = outs.select("episode_id", "subgoal_index", pl.col("step").alias("oracle_step"),
                              pl.col("success").alias("oracle_success"))
    df = (per_step.join(outs, on=["episode_id", "subgoal_index"], how="inner")
          .join(records.select("episode_id", "seed", "lo"), on="episode_id", how="left")
          .join(precision, on=["task", "lo"], how="left")
          .join(_oracles(records), on="episode_id", how="left")
          .join(oracle_outs, left_on=["oracle_episode_id", "subgoal_index"], right_on=["episode_id", "subgoal_index"],
                how="left"))
    has_oracle = pl.col("oracle_episode_id").is_not_null()
    df = df.with_columns(
        pl.when(pl.col("precision_m").is_null()).then(pl.lit("default")).otherwise(pl.lit("oracle curve"))
        .alias("precision_source"),
        pl.col("precision_m").fill_null(bad_goal_m),
        # an oracle that never got an outcome for the step (it ended first) failed it
        pl.when(has_oracle).then(pl.col("oracle_success").fill_null(False)).alias("oracle_success"),
    ).with_columns(
        pl.when(pl.col("success")).then(pl.lit("success"))
        .when(has_oracle & pl.col("oracle_success")).then(pl.lit("bad goal"))
        .when(has_oracle).then(pl.lit("bad execution"))
        .when(pl.col("goal_error_m") > pl.col("precision_m")).then(pl.lit("bad goal"))
        .otherwise(pl.lit("bad execution")).alias("attribution"))
    return df.select(list(SCHEMA)).cast(SCHEMA).sort(["episode_id", "subgoal_index"])  # type: ignore[arg-type]


def attribution_counts(attributed: pl.DataFrame, by: str = "policy") -> pl.DataFrame:
    """Per ``by``: failed steps ``n``, ``bad goal`` / ``bad execution`` counts, how many were judged
    with an oracle, and the bad-goal share with its Wilson interval (%)."""
    failed = attributed.filter(~pl.col("success"))
    rows = []
    for (key,), g in failed.group_by(by, maintain_order=True):
        bad = int((g["attribution"] == "bad goal").sum())
        ci = wilson_ci(bad, g.height)
        rows.append({by: key, "failed steps": g.height, "bad goal": bad, "bad execution": g.height - bad,
                     "with oracle": int(g["oracle_episode_id"].is_not_null().sum()),
                     "bad goal % [95% Wilson]": f"{ci.pct:.0f} [{ci.low_pct:.0f}, {ci.high_pct:.0f}]"})
    schema = {by: pl.Utf8, "failed steps": pl.Int64, "bad goal": pl.Int64, "bad execution": pl.Int64,
              "with oracle": pl.Int64, "bad goal % [95% Wilson]": pl.Utf8}
    return pl.DataFrame(rows, schema=schema, orient="row").sort(by)
