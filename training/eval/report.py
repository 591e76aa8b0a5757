"""``ghost report``: the paper's tables from the catalog's rollout episodes.

One row per (label, checkpoint, task, goal noise) — ``goal_noise_m`` is the oracle's displacement of
the true goals (``ghost eval --goal-noise-m``, 0 for every other rollout); the label is ``ghost eval --label`` (default: the method),
so two GHOST variants with different π_hi runs are two rows. Columns: trials ``n``; ``success``,
mean ± half-width of the 95% percentile bootstrap CI clipped to [0, 100]
(``ghost_logs.analysis.stats.bootstrap_ci``, the dashboard's one implementation); the k-step
columns (first k task steps succeeded); goal-prediction error of the sampled goal against the
simulator's true next sub-goal, median and 90th percentile per keypoint (m); inference time per
executed step of π_hi and π_lo (ms, total inference time over total steps, from the episode
records' ``extra.hi_ms_per_step`` / ``extra.lo_ms_per_step``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl

from ghost_logs.errors import TrainingError

KEYPOINTS = ("base", "left_tip", "right_tip", "center")
GROUP = ("label", "checkpoint", "task", "goal_noise_m")


def report_table(workspace: str | Path, where: str | None = None, *, n_boot: int = 2000, seed: int = 0) -> pl.DataFrame:
    """The report as a frame (numbers, not strings); ``where`` narrows the rollout episodes
    (an untrusted catalog predicate over ``episodes``)."""
    from ghost_logs.analysis.stats import bootstrap_ci, goal_errors, kstep_table
    from ghost_logs.catalog.catalog import Catalog

    with Catalog(workspace) as cat, cat.snapshot():
        eps = cat.episodes(where, columns=["episode_id", "kind", "status", "policy", "checkpoint", "task",
                                           "num_steps", "extra_json", "relabelled_from"])
        # a relabelled copy (`ghost relabel`) is training data, not another trial
        eps = eps.filter((pl.col("kind") == "rollout") & (pl.col("status") == "ok") & pl.col("relabelled_from").is_null())
        if eps.height == 0:
            raise TrainingError(f"no rollout episodes in {workspace}'s catalog"
                                + (f" match {where!r}" if where else "") + "; run `ghost eval` first")
        extra = [json.loads(x or "{}") for x in eps["extra_json"].to_list()]
        eps = eps.with_columns(
            pl.Series("label", [e.get("label") or p for e, p in zip(extra, eps["policy"].to_list(), strict=True)]),
            pl.Series("hi_ms", [float(e.get("hi_ms_per_step", "nan")) for e in extra]),
            pl.Series("lo_ms", [float(e.get("lo_ms_per_step", "nan")) for e in extra]),
            pl.Series("goal_noise_m", [float(e.get("goal_noise_m", 0.0)) for e in extra], dtype=pl.Float64),
            pl.col("checkpoint").fill_null(""),
        )
        ids = eps.select("episode_id", "label", "goal_noise_m")
        ks = kstep_table(cat).join(ids, on="episode_id", how="inner")
        ge = goal_errors(cat).join(ids, on="episode_id", how="inner")
    rows = []
    for key, g in eps.group_by(list(GROUP), maintain_order=True):
        row: dict[str, object] = dict(zip(GROUP, key, strict=True))
        gk = ks.filter(pl.col("label") == row["label"], pl.col("checkpoint") == row["checkpoint"],
                       pl.col("task") == row["task"], pl.col("goal_noise_m") == row["goal_noise_m"])
        kmax = int(gk["k"].max() or 0) if gk.height else 0
        row["n"] = g.height
        for k in range(1, kmax + 1):
            ci = bootstrap_ci(gk.filter(pl.col("k") == k)["success"].to_numpy(), n_boot=n_boot, seed=seed)
            row[f"k{k}_pct"], row[f"k{k}_hw_pct"] = ci.mean_pct, ci.half_width_pct
        row["success_pct"] = row.get(f"k{kmax}_pct", float("nan"))
        row["success_hw_pct"] = row.get(f"k{kmax}_hw_pct", float("nan"))
        gg = ge.filter(pl.col("label") == row["label"], pl.col("checkpoint") == row["checkpoint"],
                       pl.col("task") == row["task"], pl.col("goal_noise_m") == row["goal_noise_m"])
        row["goal_predictions"] = gg.height
        for name in KEYPOINTS:
            e = gg[f"error_{name}_m"].to_numpy() if gg.height else np.array([])
            row[f"goal_{name}_med_m"] = float(np.median(e)) if len(e) else float("nan")
            row[f"goal_{name}_p90_m"] = float(np.percentile(e, 90)) if len(e) else float("nan")
        steps = g["num_steps"].to_numpy().astype(np.float64)
        for lvl in ("hi", "lo"):
            ms = g[f"{lvl}_ms"].to_numpy()
            ok = np.isfinite(ms)
            row[f"{lvl}_ms_per_step"] = float((ms[ok] * steps[ok]).sum() / steps[ok].sum()) if ok.any() and steps[ok].sum() else float("nan")
        rows.append(row)
    return pl.DataFrame(rows).sort(["task", "label", "checkpoint"])


def _pm(mean: object, hw: object) -> str:
    if mean is None or not np.isfinite(mean):  # type: ignore[arg-type]
        return "–"
    return f"{mean:.1f} ± {hw:.1f}"


def _num(x: object, fmt: str) -> str:
    return "–" if x is None or not np.isfinite(x) else format(x, fmt)  # type: ignore[arg-type]


def paper_table(df: pl.DataFrame) -> pl.DataFrame:
    """The paper-style cells as text: success and k-step columns as ``mean ± half-width``, errors in m."""
    ks = sorted({int(c[1:-4]) for c in df.columns if c.startswith("k") and c.endswith("_pct") and "_hw" not in c})
    head = ["method", "task", "checkpoint", "n", "success %", *[f"{k}-step %" for k in ks],
            *[f"goal err {n} med/p90 m" for n in KEYPOINTS], "π_hi ms/step", "π_lo ms/step"]
    rows = []
    for r in df.iter_rows(named=True):
        rows.append([r["label"], r["task"], r["checkpoint"] or "–", str(r["n"]), _pm(r["success_pct"], r["success_hw_pct"]),
                     *[_pm(r.get(f"k{k}_pct"), r.get(f"k{k}_hw_pct")) for k in ks],
                     *[f"{_num(r[f'goal_{n}_med_m'], '.3f')}/{_num(r[f'goal_{n}_p90_m'], '.3f')}" for n in KEYPOINTS],
                     _num(r["hi_ms_per_step"], ".1f"), _num(r["lo_ms_per_step"], ".1f")])
    return pl.DataFrame(rows, schema={h: pl.Utf8 for h in head}, orient="row")


def format_markdown(df: pl.DataFrame) -> str:
    """The paper-style table (:func:`paper_table`) in Markdown."""
    cells = paper_table(df)
    lines = ["| " + " | ".join(cells.columns) + " |", "|" + "|".join("---" for _ in cells.columns) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in cells.iter_rows()]
    return "\n".join(lines)


def report(workspace: str | Path, where: str | None = None, fmt: str = "markdown") -> str:
    """``ghost report`` as a function: the table as markdown or csv text."""
    if fmt not in ("markdown", "csv"):
        raise TrainingError(f"report format {fmt!r} is not markdown or csv")
    df = report_table(workspace, where)
    return format_markdown(df) if fmt == "markdown" else df.write_csv()
