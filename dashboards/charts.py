"""Altair charts the pages share; every axis says its unit."""

from __future__ import annotations

import altair as alt
import polars as pl


def count_bars(df: pl.DataFrame, column: str, title: str | None = None) -> alt.Chart:
    """Horizontal bars of ``count`` per ``column`` value (a facet's counts)."""
    return alt.Chart(df.to_pandas()).mark_bar().encode(
        x=alt.X("count:Q", title="episodes"),
        # No vertical axis title: a rotated word longer than the plot squeezes the bars (the page's
        # caption names the facet); ``title`` still labels it where a caller asks.
        y=alt.Y(f"{column}:N", sort="-x", title=title),
        tooltip=[column, "count"],
    # Streamlit fits a stretched chart's *whole* height (axes included) to this number, so leave
    # room for the x axis and its title below the bars, or two bars squeeze into a few pixels.
    ).properties(height=60 + 26 * max(df.height, 1))


def timeline(tl: pl.DataFrame, subgoals: pl.DataFrame, outcomes: pl.DataFrame, confidence: bool) -> alt.LayerChart | alt.VConcatChart:
    """Gripper opening (mm) and closed state over steps, sub-goals by source, outcomes; with
    ``confidence`` (tracked hands) the keypoint confidence below. Selection ``t``: the clicked step."""
    base = alt.Chart(tl.to_pandas())
    opening = base.mark_line(color="#4c78a8").encode(
        x=alt.X("step:Q", title="step"), y=alt.Y("gripper_opening_mm:Q", title="gripper opening (mm)"),
        tooltip=["step", "time_s", "gripper_opening_mm", "gripper_closed"])
    closed = base.transform_filter("datum.gripper_closed").mark_tick(color="#e45756", thickness=2).encode(
        x="step:Q", y=alt.value(4), tooltip=[alt.Tooltip("step:Q", title="closed at step")])
    pick = alt.selection_point(name="t", fields=["step"], nearest=True, on="click")
    targets = base.mark_point(opacity=0).encode(x="step:Q", y="gripper_opening_mm:Q").add_params(pick)
    layers: list[alt.Chart] = [opening, closed, targets]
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
    top = alt.layer(*layers).properties(height=180).resolve_scale(color="independent", shape="independent")
    if not (confidence and tl.height):
        return top
    conf = base.mark_line(color="#72b7b2").encode(
        x=alt.X("step:Q", title="step"),
        y=alt.Y("min_keypoint_confidence:Q", title="keypoint confidence (0–1, min of 4)", scale=alt.Scale(domain=[0, 1])),
        tooltip=["step", "min_keypoint_confidence"])
    return alt.vconcat(top, conf.properties(height=90))


def goal_error_over_time(df: pl.DataFrame) -> alt.LayerChart:
    pdf = df.to_pandas()
    line = alt.Chart(pdf).mark_line(point=True).encode(
        x=alt.X("step:Q", title="step"), y=alt.Y("mean_error_m:Q", title="goal error (m)"),
        color=alt.Color("subgoal_index:N", title="sub-goal"),
        tooltip=["step", "subgoal_index", "mean_error_m", "best_component_error_m"])
    best = alt.Chart(pdf).mark_line(strokeDash=[2, 2], color="gray").encode(x="step:Q", y="best_component_error_m:Q")
    return alt.layer(line, best).properties(height=160, title="mean keypoint error of the sampled goal; dashed: best component")
