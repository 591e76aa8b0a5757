"""Where the low level's grasps land: at every gripper close of a rollout, the grasp centre against
the goal the low level was given (the goal prediction in force) and against the true goal.

It separates the two halves of "bad goal or bad execution?" on every grasp, oracle or not:

- ``landing_to_given_m`` large — execution: π_lo did not close where it was told;
- ``given_to_true_m`` large — the goal: it was told the wrong place (0 for an oracle);
- ``landing_to_true_m`` — what the task sees.

A close is a step whose ``gripper_closed`` is true after a step where it was not (the first step
counts when it starts closed only if a goal was in force). Distances are between grasp-centre
keypoints (index :data:`CENTRE` of the (4, 3) keypoints), metres, in the world frame.
"""

from __future__ import annotations

import polars as pl

from ghost_logs.analysis.stats import GROUP_COLUMNS, KEYPOINT_NAMES, ROLLOUTS
from ghost_logs.catalog.catalog import Catalog

CENTRE = KEYPOINT_NAMES.index("center")  # of the (4, 3) keypoints: the grasp centre

SCHEMA = {"episode_id": pl.Utf8, "path": pl.Utf8, **{c: pl.Utf8 for c in GROUP_COLUMNS}, "step": pl.Int32,
          "goal_step": pl.Int32, "subgoal_index": pl.Int32, "landing_to_given_m": pl.Float64,
          "given_to_true_m": pl.Float64, "landing_to_true_m": pl.Float64}

# One query over the steps view (every generation file) and the goal predictions: only the closes
# and their grasp centres leave DuckDB, never a rollout's every step. DuckDB arrays are 1-based.
_C = CENTRE + 1
LANDINGS_SQL = f"""
WITH r AS (SELECT episode_id, path, {", ".join(f"coalesce({c}, '') AS {c}" for c in GROUP_COLUMNS)}
           FROM episodes WHERE {ROLLOUTS}),
s AS (SELECT s.episode_id, s.step, s.gripper_closed, s.keypoints_m[{_C}] AS land,
             lag(s.gripper_closed) OVER (PARTITION BY s.episode_id ORDER BY s.step) AS was_closed
      FROM steps s SEMI JOIN r ON s.episode_id = r.episode_id),
closes AS (SELECT episode_id, step, land FROM s
           WHERE gripper_closed AND NOT coalesce(was_closed, false) AND land IS NOT NULL),
g AS (SELECT episode_id, step AS goal_step, subgoal_index, sampled_m[{_C}] AS given, target_m[{_C}] AS truth
      FROM goal_predictions g SEMI JOIN r ON g.episode_id = r.episode_id
      WHERE target_m IS NOT NULL AND sampled_m IS NOT NULL
      -- two predictions at one step: the later sub-goal's is the one in force
      QUALIFY row_number() OVER (PARTITION BY episode_id, step ORDER BY subgoal_index DESC) = 1)
SELECT c.episode_id, r.path, {", ".join(f"r.{c}" for c in GROUP_COLUMNS)}, c.step, g.goal_step, g.subgoal_index,
       array_distance(c.land, g.given) AS landing_to_given_m, array_distance(g.given, g.truth) AS given_to_true_m,
       array_distance(c.land, g.truth) AS landing_to_true_m
FROM closes c ASOF JOIN g ON c.episode_id = g.episode_id AND c.step >= g.goal_step
JOIN r ON c.episode_id = r.episode_id
ORDER BY c.episode_id, c.step
"""


def grasp_landings(catalog: Catalog) -> pl.DataFrame:
    """One row per gripper close of an ok rollout that has a goal in force (the latest prediction
    with a true goal made at or before the close) (columns: :data:`SCHEMA`)."""
    out = catalog.aggregate(LANDINGS_SQL, what="grasp landings")
    return out.select(list(SCHEMA)).cast(SCHEMA)  # type: ignore[arg-type]


def landing_summary(landings: pl.DataFrame, by: tuple[str, ...] = ("policy", "task")) -> pl.DataFrame:
    """Per group: grasps, and the median of each distance (m)."""
    return landings.group_by(list(by)).agg(
        pl.len().alias("grasps"), pl.col("landing_to_given_m").median().alias("median_landing_to_given_m"),
        pl.col("given_to_true_m").median().alias("median_given_to_true_m"),
        pl.col("landing_to_true_m").median().alias("median_landing_to_true_m")).sort(list(by))
