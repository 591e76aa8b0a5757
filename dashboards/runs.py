"""Runs: config (and what differs between the chosen runs), split, curves and final values of training runs."""

from __future__ import annotations

import altair as alt
import streamlit as st

from dashboards.context import header, open_catalog, show_error, workspace
from ghost_logs.analysis import browse
from ghost_logs.errors import GhostError
from ghost_logs.workspace import METRICS_FILE, RUNS_DIR


def main() -> None:
    ws = workspace()
    header("Runs", ws)
    cat = open_catalog(ws)
    try:
        runs = cat.runs()
    except GhostError as exc:
        show_error(exc)
        return
    if runs.height == 0:
        st.info("No training runs in the catalog yet. Train one from a split, e.g. "
                "`ghost train METHOD --split SPLIT --workspace WORKSPACE`, then run `ghost index` to list it here.")
        return
    st.subheader(f"{runs.height} runs")
    st.dataframe(runs.drop("config_json"), hide_index=True)
    chosen = st.multiselect("compare runs", runs["run_id"].to_list(), default=runs["run_id"].to_list()[:3], key="runs")
    if not chosen:
        return
    configs = {}
    for col, rid in zip(st.columns(len(chosen)), chosen, strict=True):
        row = runs.filter(runs["run_id"] == rid).row(0, named=True)
        configs[rid] = browse.run_config(row)
        with col:
            st.markdown(f"**{rid}** · {row['method'] or '?'} · split `{row['split'] or '?'}` · {row['status'] or ''}")
            st.json(configs[rid], expanded=False)
    if len(chosen) > 1:
        diff = browse.config_diff(configs)
        st.markdown(f"**config differences** ({diff.height} keys differ)")
        if diff.height:
            st.dataframe(diff, hide_index=True, key="config_diff")
    evals = browse.run_evaluations([runs.filter(runs["run_id"] == rid).row(0, named=True) for rid in chosen])
    if evals.height:
        st.markdown("**offline evaluations** (`ghost eval-actions`: metres and degrees, beside holding still)")
        st.dataframe(evals, hide_index=True)
    metrics = browse.run_metrics(ws, chosen)
    if metrics.height == 0:
        st.info(f"None of these runs has logged metrics yet ({RUNS_DIR}/<run-id>/{METRICS_FILE}).")
        return
    for problem in metrics["problem"].drop_nulls().unique().to_list():
        st.warning(problem)
    data = metrics.drop_nulls("value")
    st.markdown("**final values** (last logged step of each metric)")
    st.dataframe(browse.final_values(data), hide_index=True, key="final_values")
    # one panel per metric with its unit in the title (an objective per method); points on the
    # lines: a validation metric logged every few hundred steps shows as its points
    data = browse.metric_panels(data, dict(zip(runs["run_id"].to_list(), runs["method"].to_list(), strict=True)))
    chart = alt.Chart(data.to_pandas()).mark_line(point=True).encode(
        x=alt.X("step:Q", title="training step"), y=alt.Y("value:Q", title=None),
        color=alt.Color("run_id:N", title="run", legend=alt.Legend(orient="top", labelLimit=400)),
        tooltip=["run_id", "metric", "step", "value"],
    ).properties(height=200).facet(facet=alt.Facet("panel:N", title=None, header=alt.Header(labelLimit=400)),
                                   columns=2).resolve_scale(y="independent")
    st.altair_chart(chart)
