"""Altair charts the pages share; every axis says its unit."""

from __future__ import annotations

import altair as alt
import polars as pl


def count_bars(df: pl.DataFrame, column: str, title: str | None = None) -> alt.Chart:
    """Horizontal bars of ``count`` per ``column`` value (a facet's counts)."""
    return alt.Chart(df.to_pandas()).mark_bar().encode(
        x=alt.X("count:Q", title="episodes"),
        y=alt.Y(f"{column}:N", sort="-x", title=title or column),
        tooltip=[column, "count"],
    ).properties(height=max(60, 22 * df.height))


def timeline(tl: pl.DataFrame, subgoals: pl.DataFrame, outcomes: pl.DataFrame, step: int,
             confidence: bool) -> alt.LayerChart:
    """Gripper opening (mm) and closed state over steps, sub-goals by source, outcomes, the current step."""
    base = alt.Chart(tl.to_pandas())
    opening = base.mark_line(color="#4c78a8").encode(
        x=alt.X("step:Q", title="step"), y=alt.Y("gripper_opening_mm:Q", title="gripper opening (mm)"),
        tooltip=["step", "time_s", "gripper_opening_mm", "gripper_closed"])
    closed = base.transform_filter("datum.gripper_closed").mark_tick(color="#e45756", thickness=2).encode(
        x="step:Q", y=alt.value(4), tooltip=[alt.Tooltip("step:Q", title="closed at step")])
    layers: list[alt.Chart] = [opening, closed]
    if confidence and tl.height:
        layers.append(base.mark_line(color="#72b7b2", strokeDash=[3, 2]).encode(
            x="step:Q", y=alt.Y("conf_mm:Q", title=None), tooltip=["step", "min_keypoint_confidence"]
        ).transform_calculate(conf_mm="datum.min_keypoint_confidence * 100"))
    if subgoals.height:
        sg = alt.Chart(subgoals.select("step", "label", "source").to_pandas())
        layers.append(sg.mark_rule(strokeWidth=2).encode(
            x="step:Q", color=alt.Color("source:N", title="sub-goal source"), tooltip=["label", "source", "step"]))
    if outcomes.height:
        oc = outcomes.select("step", "label", "success", "failure_reason").to_pandas()
        layers.append(alt.Chart(oc).mark_point(size=120, filled=True).encode(
            x="step:Q", y=alt.value(12),
            shape=alt.Shape("success:N", title="step outcome"),
            fill=alt.Fill("success:N", scale=alt.Scale(domain=[True, False], range=["#54a24b", "#e45756"]),
                          legend=None),
            tooltip=["label", "success", "failure_reason", "step"]))
    now = alt.Chart(pl.DataFrame({"step": [step]}).to_pandas()).mark_rule(color="black", strokeDash=[4, 4]).encode(x="step:Q")
    return alt.layer(*layers, now).properties(height=180).resolve_scale(color="independent", shape="independent")


def goal_error_over_time(df: pl.DataFrame, step: int) -> alt.LayerChart:
    pdf = df.to_pandas()
    line = alt.Chart(pdf).mark_line(point=True).encode(
        x=alt.X("step:Q", title="step"), y=alt.Y("mean_error_m:Q", title="goal error (m, mean over keypoints)"),
        color=alt.Color("subgoal_index:N", title="sub-goal"),
        tooltip=["step", "subgoal_index", "mean_error_m", "best_component_error_m"])
    best = alt.Chart(pdf).mark_line(strokeDash=[2, 2], color="gray").encode(x="step:Q", y="best_component_error_m:Q")
    now = alt.Chart(pl.DataFrame({"step": [step]}).to_pandas()).mark_rule(color="black", strokeDash=[4, 4]).encode(x="step:Q")
    return alt.layer(line, best, now).properties(height=160)
