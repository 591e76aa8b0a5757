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

import numpy as np
import polars as pl

from ghost_logs.analysis.stats import _IN_ROLLOUTS, GROUP_COLUMNS, KEYPOINT_NAMES, rollout_episodes
from ghost_logs.catalog.catalog import Catalog

CENTRE = KEYPOINT_NAMES.index("center")  # of the (4, 3) keypoints: the grasp centre

SCHEMA = {"episode_id": pl.Utf8, "path": pl.Utf8, **{c: pl.Utf8 for c in GROUP_COLUMNS}, "step": pl.Int32,
          "goal_step": pl.Int32, "subgoal_index": pl.Int32, "landing_to_given_m": pl.Float64,
          "given_to_true_m": pl.Float64, "landing_to_true_m": pl.Float64}


def grasp_closes(catalog: Catalog) -> pl.DataFrame:
    """(episode_id, step, centre_m (3,)) of every gripper close in the ok rollouts."""
    s = catalog.steps(_IN_ROLLOUTS, columns=["episode_id", "step", "gripper_closed", "keypoints_m"])
    if s.height == 0:
        return pl.DataFrame(schema={"episode_id": pl.Utf8, "step": pl.Int32, "centre_m": pl.Array(pl.Float64, 3)})
    s = s.sort("episode_id", "step").with_columns(
        pl.col("gripper_closed").shift(1).over("episode_id").fill_null(False).alias("was_closed"))
    closes = s.filter(pl.col("gripper_closed") & ~pl.col("was_closed") & pl.col("keypoints_m").is_not_null())
    centre = closes["keypoints_m"].to_numpy().reshape(-1, 4, 3)[:, CENTRE] if closes.height else np.zeros((0, 3))
    return closes.select("episode_id", "step").with_columns(
        pl.Series("centre_m", centre, dtype=pl.Array(pl.Float64, 3)))


def grasp_landings(catalog: Catalog) -> pl.DataFrame:
    """One row per gripper close that has a goal in force with a true goal (columns: :data:`SCHEMA`)."""
    closes = grasp_closes(catalog)
    gp = catalog.goal_predictions(f"{_IN_ROLLOUTS} AND target_m IS NOT NULL AND sampled_m IS NOT NULL",
                                  columns=["episode_id", "step", "subgoal_index", "sampled_m", "target_m"])
    if closes.height == 0 or gp.height == 0:
        return pl.DataFrame(schema=SCHEMA)
    given = gp["sampled_m"].to_numpy().reshape(-1, 4, 3)[:, CENTRE]
    true = gp["target_m"].to_numpy().reshape(-1, 4, 3)[:, CENTRE]
    gp = gp.select("episode_id", pl.col("step").alias("goal_step"), "subgoal_index").with_columns(
        pl.Series("given_m", given, dtype=pl.Array(pl.Float64, 3)),
        pl.Series("true_m", true, dtype=pl.Array(pl.Float64, 3))).sort("episode_id", "goal_step")
    # the goal in force at a close: the latest prediction made at or before it (both sides are sorted
    # by step within each episode, which polars cannot check when grouping)
    joined = closes.sort("episode_id", "step").join_asof(gp, left_on="step", right_on="goal_step", by="episode_id",
                                                          strategy="backward", check_sortedness=False
                                                          ).drop_nulls("goal_step")
    if joined.height == 0:
        return pl.DataFrame(schema=SCHEMA)
    land = joined["centre_m"].to_numpy().reshape(-1, 3)
    g = joined["given_m"].to_numpy().reshape(-1, 3)
    t = joined["true_m"].to_numpy().reshape(-1, 3)
    out = joined.select("episode_id", "step", "goal_step", "subgoal_index").with_columns(
        pl.Series("landing_to_given_m", np.linalg.norm(land - g, axis=1)),
        pl.Series("given_to_true_m", np.linalg.norm(g - t, axis=1)),
        pl.Series("landing_to_true_m", np.linalg.norm(land - t, axis=1)))
    eps = rollout_episodes(catalog).select("episode_id", "path", *GROUP_COLUMNS)
    out = out.join(eps, on="episode_id", how="inner").with_columns(*(pl.col(c).fill_null("") for c in GROUP_COLUMNS))
    return out.select(list(SCHEMA)).cast(SCHEMA)  # type: ignore[arg-type]


def landing_summary(landings: pl.DataFrame, by: tuple[str, ...] = ("policy", "task")) -> pl.DataFrame:
    """Per group: grasps, and the median of each distance (m)."""
    return landings.group_by(list(by)).agg(
        pl.len().alias("grasps"), pl.col("landing_to_given_m").median().alias("median_landing_to_given_m"),
        pl.col("given_to_true_m").median().alias("median_given_to_true_m"),
        pl.col("landing_to_true_m").median().alias("median_landing_to_true_m")).sort(list(by))
