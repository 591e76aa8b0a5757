"""Altair charts the pages share; every axis says its unit, every time axis carries the step cursor."""

from __future__ import annotations

import altair as alt
import polars as pl

from dashboards.palette import SEVERITY_COLOURS

# What each mark of the timeline is, one legend for all of them (and none shares the line's blue).
MARKS = {"gripper opening": "#4c78a8", "gripper closed": "#e45756", "sub-goal (gripper)": "#b279a2",
         "sub-goal (annotation)": "#f58518", "sub-goal (true)": "#72b7b2", "step succeeded": "#54a24b",
         "step failed": "#d62728", "current step": "#222222",
         **{f"finding ({sev})": c for sev, c in SEVERITY_COLOURS.items()}}


def fit_x(chart: alt.TopLevelMixin) -> alt.TopLevelMixin:
    """Stretch to the container's width, but keep ``height`` the plot's own: Streamlit's default
    ("fit", padding included) squeezes the plot to what a legend and axes leave of the height."""
    return chart.properties(autosize=alt.AutoSizeParams(type="fit-x", contains="padding"))


def _marks(field: str = "what") -> alt.Color:
    return alt.Color(f"{field}:N", title=None, scale=alt.Scale(domain=list(MARKS), range=list(MARKS.values())),
                     legend=alt.Legend(orient="bottom", columns=4, labelLimit=220, symbolType="square"))


CURSOR = "cursor_step"  # the Vega parameter that places a faceted chart's cursor (signals)
CURSOR_DATA = "ghost_cursor"  # the named dataset that places every other chart's cursor: one row, ``step``


def cursor(step: int | None, legend: bool = False) -> list[alt.Chart]:
    """The current step as a dark dashed rule over the one row of the named dataset
    :data:`CURSOR_DATA` (none when ``step`` is None); ``legend``: an entry in the timeline's marks
    legend (other charts colour by their own field, so a fixed colour there). A slider move changes
    only that dataset (:func:`at_step`): the spec stays the same, so the browser updates the chart's
    data in place instead of drawing it anew."""
    if step is None:
        return []
    rule = alt.Chart(alt.NamedData(CURSOR_DATA)).mark_rule(strokeWidth=2, strokeDash=[4, 2],
                                                           color=MARKS["current step"])
    return [rule.encode(x="step:Q", tooltip=["step:Q"], **({"color": _marks()} if legend else {}))]


def at_step(spec: dict, step: int) -> dict:
    """A chart's Vega-Lite dict with the cursor moved to ``step``: the :data:`CURSOR_DATA` row, or
    (a faceted chart) parameter :data:`CURSOR`; no rebuild, no re-validation, datasets shared."""
    import copy

    out = {k: v for k, v in spec.items() if k != "datasets"}
    out["datasets"] = {**spec.get("datasets", {}), CURSOR_DATA: [{"step": step, "what": "current step"}]}
    if not any(isinstance(p, dict) and p.get("name") == CURSOR for p in spec.get("params", [])):
        return out
    out["params"] = copy.deepcopy(spec["params"])
    for p in out["params"]:
        if isinstance(p, dict) and p.get("name") == CURSOR:
            p["value"] = step
    return out


def finding_bands(findings: pl.DataFrame, num_steps: int) -> list[alt.Chart]:
    """`ghost doctor`'s findings as translucent bands over their steps (a whole-episode finding spans
    the axis), coloured by severity, rule and message in the tooltip; none without findings."""
    if not findings.height:
        return []
    last = max(num_steps - 1, 0)
    df = findings.select(
        "rule", "severity", "message", pl.format("finding ({})", "severity").alias("what"),
        pl.col("first_step").fill_null(0).alias("from_step"), pl.col("last_step").fill_null(last).alias("to_step"),
    ).with_columns((pl.col("from_step") - 0.5).clip(0, last).alias("x0"),  # a one-step finding is one step wide
                   (pl.col("to_step") + 0.5).clip(0, max(last, 1)).alias("x1"))
    return [alt.Chart(df.to_pandas()).mark_rect(opacity=0.25).encode(
        x="x0:Q", x2="x1:Q", color=_marks(),
        tooltip=["rule", "severity", alt.Tooltip("from_step:Q", title="first step"),
                 alt.Tooltip("to_step:Q", title="last step"), "message"])]


def timeline(tl: pl.DataFrame, subgoals: pl.DataFrame, outcomes: pl.DataFrame, confidence: bool,
             step: int | None = None, findings: pl.DataFrame | None = None) -> alt.LayerChart | alt.VConcatChart:
    """Gripper opening (mm) and closed steps, sub-goals by source, outcomes, `ghost doctor`'s findings
    as bands, the step cursor; with ``confidence`` (tracked hands) the keypoint confidence below.
    Selection ``t``: the clicked step."""
    x = alt.X("step:Q", title="step", scale=alt.Scale(domain=[0, max(tl.height - 1, 1)], nice=False))
    base = alt.Chart(tl.with_columns(pl.lit("gripper opening").alias("what")).to_pandas())
    opening = base.mark_line().encode(
        x=x, y=alt.Y("gripper_opening_mm:Q", title="gripper opening (mm)", axis=alt.Axis(titleLimit=400)),
        color=_marks(), tooltip=["step", "time_s", "gripper_opening_mm", "gripper_closed"])
    closed = base.transform_filter("datum.gripper_closed").transform_calculate(what="'gripper closed'").mark_tick(
        thickness=3, size=10).encode(x="step:Q", y=alt.value(4), color=_marks(),
                                     tooltip=[alt.Tooltip("step:Q", title="closed at step")])
    pick = alt.selection_point(name="t", fields=["step"], nearest=True, on="click")
    targets = base.mark_point(opacity=0).encode(x="step:Q", y="gripper_opening_mm:Q").add_params(pick)
    # bands first, so the line and the click targets lie above them
    layers: list[alt.Chart] = [*finding_bands(findings if findings is not None else pl.DataFrame(), tl.height),
                               opening, closed, targets]
    if subgoals.height:
        sg = subgoals.select("step", "label", "source", pl.format("sub-goal ({})", "source").alias("what"))
        layers.append(alt.Chart(sg.to_pandas()).mark_rule(strokeWidth=2).encode(
            x="step:Q", color=_marks(), tooltip=["label", "source", "step"]))
    if outcomes.height:
        oc = outcomes.select("step", "label", "success", "failure_reason",
                             pl.when(pl.col("success")).then(pl.lit("step succeeded")).otherwise(pl.lit("step failed"))
                             .alias("what"))
        layers.append(alt.Chart(oc.to_pandas()).mark_point(size=120, filled=True, shape="diamond").encode(
            x="step:Q", y=alt.value(14), color=_marks(), tooltip=["label", "success", "failure_reason", "step"]))
    top = alt.layer(*layers, *cursor(step, legend=True)).properties(height=180)
    if not (confidence and tl.height):
        return fit_x(top)
    conf = alt.Chart(tl.to_pandas()).mark_line(color="#72b7b2").encode(
        x=x, y=alt.Y("min_keypoint_confidence:Q", title="keypoint confidence (0–1, min of 4)",
                     scale=alt.Scale(domain=[0, 1]), axis=alt.Axis(titleLimit=400)),
        tooltip=["step", "min_keypoint_confidence"])
    return alt.vconcat(top, alt.layer(conf, *cursor(step)).properties(height=90))


def goal_error_over_time(df: pl.DataFrame, num_steps: int, step: int | None = None) -> alt.LayerChart:
    pdf = df.with_columns(pl.format("sub-goal {}", "subgoal_index").alias("sub-goal")).to_pandas()
    x = alt.X("step:Q", title="step", scale=alt.Scale(domain=[0, max(num_steps - 1, 1)], nice=False))
    line = alt.Chart(pdf).mark_line(point=True).encode(
        x=x, y=alt.Y("mean_error_m:Q", title="goal error (m)"),
        color=alt.Color("sub-goal:N", title="sampled goal for", legend=alt.Legend(orient="right")),
        tooltip=["step", "subgoal_index", "mean_error_m", "best_component_error_m"])
    best = alt.Chart(pdf).mark_line(strokeDash=[2, 2], color="gray").encode(x="step:Q", y="best_component_error_m:Q")
    return fit_x(alt.layer(line, best, *cursor(step))).properties(
        height=180, title=alt.TitleParams("mean keypoint error of the sampled goal (dashed: best component)",
                                          anchor="start", orient="top"))


def signals(long: pl.DataFrame, num_steps: int, step: int | None = None) -> alt.FacetChart | alt.LayerChart:
    """Per-step signals in long form (``group``, ``signal``, ``step``, ``value``), one row per group
    (its unit in the group's name), the step cursor across all."""
    x = alt.X("step:Q", title="step", scale=alt.Scale(domain=[0, max(num_steps - 1, 1)], nice=False))
    lines = alt.Chart().mark_line().encode(x=x, y=alt.Y("value:Q", title=None),
                                           color=alt.Color("signal:N", legend=alt.Legend(orient="right")),
                                           tooltip=["group", "signal", "step", alt.Tooltip("value:Q", format=".4f")])
    layers = [lines] + ([alt.Chart().transform_aggregate(n="count()", groupby=["group"]).transform_calculate(step=CURSOR).mark_rule(
        color=MARKS["current step"], strokeDash=[4, 2]).encode(x="step:Q")] if step is not None else [])
    chart = alt.layer(*layers, data=long.to_pandas()).properties(height=110).facet(
        row=alt.Row("group:N", title=None, header=alt.Header(labelAngle=0, labelAlign="left", labelLimit=300)),
    ).resolve_scale(y="independent", color="independent")
    return chart.add_params(alt.param(name=CURSOR, value=step)) if step is not None else chart
