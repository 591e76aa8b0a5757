"""Failure analysis over rollout episodes: k-step success with Wilson intervals, goal-prediction errors.

Everything here reads the catalog through :class:`~ghost_logs.catalog.catalog.Catalog` (the
``episodes``, ``outcomes``, ``goal_predictions`` and ``subgoals`` tables) and returns Polars frames,
so ``ghost report`` and the dashboard's failure-analysis page print the same numbers.

Proportions (k-step success, any rate of n trials) carry a 95% **Wilson score** interval
(:func:`wilson_ci`), which stays inside [0, 1] and keeps a real width at small n and at 0 or n
successes (the percentile bootstrap gives 0 ± 0 for 2 failures out of 2); below
:data:`SMALL_N` trials the pages say that the interval is wide.

Conventions: success rates are percentages; an episode's *k-step success* is 1 when its first
``k`` task steps (outcomes with ``subgoal_index < k``) all succeeded — a step that never got an
outcome (the rollout ended first) counts as failed. Goal errors are metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
import polars as pl

from ghost_logs.catalog.catalog import Catalog

GROUP_COLUMNS = ("policy", "checkpoint", "task")
# Evaluated rollouts: a relabelled copy (``ghost relabel``) is training data, not another trial.
ROLLOUTS = "kind = 'rollout' AND status = 'ok' AND relabelled_from IS NULL"
_IN_ROLLOUTS = f"episode_id IN (SELECT episode_id FROM episodes WHERE {ROLLOUTS})"
KEYPOINT_NAMES = ("base", "left_tip", "right_tip", "center")
# A goal this far (mean keypoint error, m) from the true sub-goal is "bad" when attributing failures
# and no oracle rollout or goal-noise curve says otherwise (ghost_logs.analysis.attribution).
BAD_GOAL_M = 0.05
# Fewer trials than this per group: the pages warn that the interval is wide (Wilson half-width
# at p = 0.5 is still ~0.2 at n = 20).
SMALL_N = 20


@dataclass(frozen=True)
class Proportion:
    """``successes`` of ``n`` trials: the rate and its Wilson score interval, in percent."""

    successes: int
    n: int
    pct: float
    low_pct: float
    high_pct: float

    def __str__(self) -> str:
        if self.n == 0:
            return "– (n = 0)"
        return f"{self.pct:.1f} [{self.low_pct:.1f}, {self.high_pct:.1f}] (n = {self.n})"


def wilson_ci(successes: int, n: int, level: float = 0.95) -> Proportion:
    """The Wilson score interval of ``successes`` / ``n`` (Wilson 1927):
    ``(p + z²/2n ± z·sqrt(p(1-p)/n + z²/4n²)) / (1 + z²/n)`` with ``z`` the normal quantile at
    ``(1 + level) / 2``. ``n = 0`` gives NaNs."""
    if not 0 < level < 1:
        raise ValueError(f"wilson_ci: level must be in (0, 1), got {level}")
    if n < 0 or not 0 <= successes <= max(n, 0):
        raise ValueError(f"wilson_ci: need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        nan = float("nan")
        return Proportion(0, 0, nan, nan, nan)
    z = NormalDist().inv_cdf((1 + level) / 2)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return Proportion(int(successes), int(n), 100 * p, 100 * max(0.0, centre - half), 100 * min(1.0, centre + half))


@dataclass(frozen=True)
class BootstrapCI:
    """Mean success and its 95% percentile-bootstrap interval, in percent.

    ``half_width_pct`` is half the percentile interval's width; ``low_pct``/``high_pct`` are
    ``mean ± half_width`` clipped to [0, 100] (what the tables print as ``mean ± half_width``).
    """

    mean_pct: float
    half_width_pct: float
    low_pct: float
    high_pct: float
    n: int

    def __str__(self) -> str:
        return f"{self.mean_pct:.1f} ± {self.half_width_pct:.1f}"


def bootstrap_ci(successes: object, n_boot: int = 2000, seed: int = 0, level: float = 0.95,
                 chunk: int = 256) -> BootstrapCI:
    """Percentile bootstrap of the mean of ``successes`` (N,) in {0, 1} (or [0, 1] scores).

    Resamples are ``np.random.default_rng(seed).integers(0, N, size=(n_boot, N))`` (drawn ``chunk``
    rows at a time, which is the same stream, to bound memory); the interval is the
    ``(1 - level) / 2`` and ``(1 + level) / 2`` percentiles (numpy's linear rule) of the resample
    means. Empty input gives NaNs.
    """
    x = np.asarray(successes, dtype=np.float64).reshape(-1)
    if n_boot < 1 or not 0 < level < 1:
        raise ValueError(f"bootstrap_ci: n_boot must be >= 1 and level in (0, 1), got {n_boot}, {level}")
    n = len(x)
    if n == 0:
        nan = float("nan")
        return BootstrapCI(nan, nan, nan, nan, 0)
    rng = np.random.default_rng(seed)
    means = np.empty(n_boot)
    for start in range(0, n_boot, chunk):
        rows = min(chunk, n_boot - start)
        means[start:start + rows] = x[rng.integers(0, n, size=(rows, n))].mean(axis=1)
    lo, hi = np.percentile(means, [50 * (1 - level), 50 * (1 + level)])
    mean = 100.0 * float(x.mean())
    half = 100.0 * float(hi - lo) / 2
    return BootstrapCI(mean, half, max(0.0, mean - half), min(100.0, mean + half), n)


# --------------------------------------------------------------------------- k-step success
def rollout_episodes(catalog: Catalog) -> pl.DataFrame:
    """The ok rollout episodes with their grouping columns (policy, checkpoint, task) and outcome."""
    return catalog.episodes(ROLLOUTS, columns=["episode_id", "path", "policy", "checkpoint", "task", "seed",
                                               "success", "steps_completed", "steps_total", "failure_reason",
                                               "num_steps"])


def kstep_table(catalog: Catalog) -> pl.DataFrame:
    """One row per (rollout episode, k): ``success`` (bool) of the first k task steps, and the
    ``failing_step`` to open: where the first failed task step was tried (the gripper sub-goal of its
    label, e.g. the close of a failed grasp, at or before the failed outcome — a runner logs failed
    outcomes when the rollout ends), else that outcome's step, else the last step."""
    eps = rollout_episodes(catalog)
    schema = {"episode_id": pl.Utf8, "path": pl.Utf8, **{c: pl.Utf8 for c in GROUP_COLUMNS}, "k": pl.Int32,
              "success": pl.Boolean, "failing_step": pl.Int32, "failure_reason": pl.Utf8}
    if eps.height == 0:
        return pl.DataFrame(schema=schema)
    outs = catalog.outcomes(_IN_ROLLOUTS, columns=["episode_id", "subgoal_index", "step", "success", "failure_reason",
                                                   "label"])
    attempts = _gripper_attempts(catalog)
    by_ep: dict[str, dict[int, tuple[bool, int, str]]] = {}
    for r in outs.iter_rows(named=True):  # the first outcome of a task step decides it
        step = r["step"] if r["success"] else _attempt_step(attempts.get(r["episode_id"], []), r["label"], r["step"])
        by_ep.setdefault(r["episode_id"], {}).setdefault(r["subgoal_index"], (r["success"], step,
                                                                               r["failure_reason"]))
    rows = []
    for e in eps.iter_rows(named=True):
        steps = by_ep.get(e["episode_id"], {})
        total = max(int(e["steps_total"] or 0), max(steps, default=-1) + 1)
        ok_so_far, fail_step, reason = True, max(int(e["num_steps"] or 1) - 1, 0), e["failure_reason"] or ""
        for k in range(1, total + 1):
            got = steps.get(k - 1)
            if ok_so_far and (got is None or not got[0]):
                ok_so_far = False
                if got is not None:
                    fail_step, reason = got[1], got[2] or reason
                reason = reason or ("step never reached" if got is None else "failed")
            rows.append({"episode_id": e["episode_id"], "path": e["path"],
                         **{c: e[c] or "" for c in GROUP_COLUMNS}, "k": k, "success": ok_so_far,
                         "failing_step": None if ok_so_far else fail_step,
                         "failure_reason": "" if ok_so_far else reason})
    return pl.DataFrame(rows, schema=schema, orient="row")


def _gripper_attempts(catalog: Catalog) -> dict[str, list[tuple[int, str]]]:
    """(step, label) of every rollout's gripper sub-goals, in step order."""
    sg = catalog.subgoals(f"source = 'gripper' AND {_IN_ROLLOUTS}", columns=["episode_id", "step", "label"])
    out: dict[str, list[tuple[int, str]]] = {}
    for r in sg.sort("episode_id", "step").iter_rows(named=True):
        out.setdefault(r["episode_id"], []).append((int(r["step"]), r["label"]))
    return out


def _attempt_step(attempts: list[tuple[int, str]], label: str, outcome_step: int) -> int:
    """Where a failed task step was tried: the last gripper sub-goal of its label (a failed grasp: the
    gripper's close) at or before the outcome, which a runner logs when the rollout ends."""
    tried = [s for s, lab in attempts if lab == label and s <= outcome_step]
    return tried[-1] if tried else outcome_step


def kstep_success(catalog: Catalog, by: tuple[str, ...] = ("policy", "task"), *,
                  table: pl.DataFrame | None = None) -> pl.DataFrame:
    """k-step success per group: ``n``, ``successes``, ``mean_pct`` and its 95% Wilson interval
    ``low_pct`` .. ``high_pct`` (:func:`wilson_ci`). ``table``: a :func:`kstep_table`."""
    table = kstep_table(catalog) if table is None else table
    cols = [*by, "k"]
    out_schema = {**{c: pl.Utf8 for c in by}, "k": pl.Int32, "n": pl.Int64, "successes": pl.Int64,
                  "mean_pct": pl.Float64, "low_pct": pl.Float64, "high_pct": pl.Float64}
    if table.height == 0:
        return pl.DataFrame(schema=out_schema)
    rows = []
    for key, g in table.group_by(cols, maintain_order=True):
        ci = wilson_ci(int(g["success"].sum()), g.height)
        rows.append({**dict(zip(cols, key, strict=True)), "n": ci.n, "successes": ci.successes,
                     "mean_pct": ci.pct, "low_pct": ci.low_pct, "high_pct": ci.high_pct})
    return pl.DataFrame(rows, schema=out_schema, orient="row").sort(cols)


# A number in a failure reason (a measured offset, a height, a list of them): the reason's kind is
# its text without them, so "0.069 m off centre" and "0.11 m off centre" count as one reason.
_NUM = r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
_NUMBER_LIST = rf"\[\s*{_NUM}(?:\s*,\s*{_NUM})*\s*\]"
# a whole number after a space, "(", "[", ",", "=" or ":" (not the digit of a name: "mug2"), up to a
# non-digit: a unit glued on ("0.5m") stays. No look-around in polars' regex: the character after
# the number is matched and put back, so two numbers one character apart need a second pass.
_NUMBER = rf"(^|[\s(\[,=:]){_NUM}([^\d.]|$)"


def reason_kind(reason: pl.Expr) -> pl.Expr:
    """A failure reason with its measured numbers replaced by "…" (a bracketed list by "[…]")."""
    out = reason.str.replace_all(_NUMBER_LIST, "[…]")
    return out.str.replace_all(_NUMBER, "${1}…${2}").str.replace_all(_NUMBER, "${1}…${2}")


def failure_reasons(catalog: Catalog, by: tuple[str, ...] = ("policy",), *,
                    table: pl.DataFrame | None = None) -> pl.DataFrame:
    """Why rollouts failed: count of episodes per group and kind of first failure reason
    (``failure_reason``, its numbers replaced by :func:`reason_kind`), with one full reason of each
    (``example``). ``table``: a :func:`kstep_table` already computed."""
    table = kstep_table(catalog) if table is None else table
    if table.height == 0:
        return pl.DataFrame(schema={**{c: pl.Utf8 for c in by}, "failure_reason": pl.Utf8, "count": pl.UInt32,
                                    "example": pl.Utf8})
    first = (table.filter(~pl.col("success")).sort("k").group_by("episode_id", maintain_order=True).first())
    kinds = first.with_columns(pl.col("failure_reason").alias("example"),
                               reason_kind(pl.col("failure_reason").fill_null("")).alias("failure_reason"))
    return (kinds.sort("episode_id").group_by([*by, "failure_reason"], maintain_order=True)
            .agg(pl.len().alias("count"), pl.col("example").first())
            .sort([*by, "count", "failure_reason"], descending=[False] * len(by) + [True, False]))


def episodes_behind(catalog: Catalog, *, k: int | None = None, failed: bool = True,
                    **group: str) -> pl.DataFrame:
    """The rollouts behind a bar: those of ``group`` (e.g. ``policy='ghost', task='mug-in-bin'``)
    whose k-step success is False (``failed``) or True, with the step to open (``failing_step``)."""
    table = kstep_table(catalog)
    k = int(table["k"].max() or 1) if k is None and table.height else (k or 1)
    sel = table.filter(pl.col("k") == k)
    for col, value in group.items():
        if col not in GROUP_COLUMNS:
            raise ValueError(f"episodes_behind: {col!r} is not one of {GROUP_COLUMNS}")
        if value is not None:
            sel = sel.filter(pl.col(col) == value)
    return sel.filter(pl.col("success") != failed).sort("episode_id")


# --------------------------------------------------------------------------- goal errors
def goal_errors(catalog: Catalog) -> pl.DataFrame:
    """One row per goal prediction of a rollout that has a true goal, with its group columns and:
    ``mean_error_m`` (sampled goal, mean over keypoints), ``error_<keypoint>_m``,
    ``chosen_component_error_m`` (the component nearest the sampled goal), ``best_component_error_m``,
    ``time_to_subgoal_s`` (true sub-goal's time minus the prediction's; NaN without a gripper sub-goal)."""
    eps = rollout_episodes(catalog).select("episode_id", "path", *GROUP_COLUMNS)
    gp = catalog.goal_predictions(f"{_IN_ROLLOUTS} AND target_m IS NOT NULL",
                                  columns=["episode_id", "step", "subgoal_index", "time_s", "error_m", "mean_error_m",
                                           "chosen_component_error_m", "best_component_error_m"])
    cols = {"episode_id": pl.Utf8, "path": pl.Utf8, **{c: pl.Utf8 for c in GROUP_COLUMNS}, "step": pl.Int32,
            "subgoal_index": pl.Int32, "time_s": pl.Float64, "mean_error_m": pl.Float64,
            **{f"error_{n}_m": pl.Float64 for n in KEYPOINT_NAMES}, "chosen_component_error_m": pl.Float64,
            "best_component_error_m": pl.Float64, "time_to_subgoal_s": pl.Float64}
    if gp.height == 0:
        return pl.DataFrame(schema=cols)
    err = gp["error_m"].to_numpy().reshape(-1, 4)
    sg = catalog.subgoals(f"source = 'gripper' AND {_IN_ROLLOUTS}", columns=["episode_id", "index", "time_s"])
    sg = sg.rename({"index": "subgoal_index", "time_s": "subgoal_time_s"}).unique(["episode_id", "subgoal_index"])
    df = gp.drop("error_m").with_columns(*(pl.Series(f"error_{n}_m", err[:, i]) for i, n in enumerate(KEYPOINT_NAMES)))
    df = df.join(eps, on="episode_id", how="inner").join(sg, on=["episode_id", "subgoal_index"], how="left")
    df = df.with_columns((pl.col("subgoal_time_s") - pl.col("time_s")).fill_null(float("nan")).alias("time_to_subgoal_s"))
    return df.select(list(cols)).cast(cols)  # type: ignore[arg-type]


def goal_errors_long(errors: pl.DataFrame) -> pl.DataFrame:
    """:func:`goal_errors` with one row per keypoint: ``keypoint``, ``error_m``."""
    keep = [c for c in errors.columns if not (c.startswith("error_") and c.endswith("_m"))]
    long = errors.unpivot([f"error_{n}_m" for n in KEYPOINT_NAMES], index=keep, variable_name="keypoint",
                          value_name="error_m")
    return long.with_columns(pl.col("keypoint").str.slice(6).str.strip_suffix("_m"))


def goal_error_summary(errors: pl.DataFrame, by: tuple[str, ...] = ("policy", "checkpoint")) -> pl.DataFrame:
    """Per group: predictions, median and mean error of the sampled goal, and of the chosen and best component (m)."""
    return errors.group_by(list(by)).agg(
        pl.len().alias("predictions"), pl.col("mean_error_m").median().alias("median_error_m"),
        pl.col("mean_error_m").mean().alias("mean_error_m"),
        pl.col("chosen_component_error_m").mean().alias("chosen_component_error_m"),
        pl.col("best_component_error_m").mean().alias("best_component_error_m"),
    ).sort(list(by))


def box_stats(df: pl.DataFrame, value: str, by: list[str]) -> pl.DataFrame:
    """Box-plot statistics of ``value`` per group (``n``, ``min``, ``q1``, ``median``, ``q3``, ``max``):
    a chart of 10^5 errors sends 5 numbers per box instead of every point."""
    v = pl.col(value)
    return df.group_by(by).agg(pl.len().alias("n"), v.min().alias("min"), v.quantile(0.25, "linear").alias("q1"),
                               v.median().alias("median"), v.quantile(0.75, "linear").alias("q3"),
                               v.max().alias("max")).sort(by)


def sample_rows(df: pl.DataFrame, n: int = 2000, seed: int = 0) -> pl.DataFrame:
    """At most ``n`` rows, a seeded uniform sample (for scatter plots of many points)."""
    return df if df.height <= n else df.sample(n, seed=seed)
