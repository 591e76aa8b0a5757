"""Failure analysis over rollouts: k-step success with 95% Wilson intervals and n, failure reasons,
goal-prediction errors, where grasps land against the goal given and the true one, bad goal or bad
execution judged against the same scene's oracle, and the
episodes behind every bar (opened at the failing step). One colour per method (``dashboards.palette``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import altair as alt
import polars as pl
import streamlit as st

from dashboards import links as L
from dashboards.charts import fit_x
from dashboards.context import catalog_version, header, open_catalog, show_error, workspace
from dashboards.palette import method_color
from ghost_logs.analysis import attribution as T
from ghost_logs.analysis import grasps as G
from ghost_logs.analysis import stats as A
from ghost_logs.errors import GhostError
from ghost_logs.storage import name_of

# Points per scatter (a seeded sample): each is an SVG node the browser lays out; 2,000 on each of
# four charts made the page's ~7,000 DOM nodes.
SCATTER_POINTS = 500


# cache_resource, not cache_data: a hit hands back the same frames (they are never changed in place)
# instead of unpickling every table on every visit (~25 ms of the script here)
@st.cache_resource(max_entries=4, show_spinner="computing k-step success…")
def _tables(root: str, version: tuple[int, int], by: tuple[str, ...], bad_goal_m: float) -> dict[str, pl.DataFrame]:
    from dashboards.context import _catalog

    cat = _catalog(root)
    with cat.snapshot():
        errors, table = A.goal_errors(cat), A.kstep_table(cat)
        return {"kstep": A.kstep_success(cat, by=by, table=table),
                "reasons": A.failure_reasons(cat, by=("policy",), table=table), "errors": errors,
                "attributed": T.attribute(cat, bad_goal_m, errors=errors), "table": table,
                "landings": G.grasp_landings(cat)}


@st.cache_resource(max_entries=64, show_spinner=False)
def _spec(key: tuple, name: str, _build: Callable[[], alt.TopLevelMixin]) -> dict:
    """Chart ``name``'s Vega-Lite dict, built (data prepared, Altair's validation) once per catalog
    version and page setting (``key``), not per visit: ``_build`` is not part of the cache key.
    Shared by every session: Streamlit copies a spec's top level before it changes it (its one
    nested write, an empty legend title, is the same every time)."""
    return _build().to_dict()


def chart(t: dict[str, Any], name: str, build: Callable[[], alt.TopLevelMixin], where: Any = st, **kw: Any) -> Any:
    """Draw chart ``name`` (``build`` makes it) from the per-version cache; returns the selection event."""
    return where.vega_lite_chart(_spec(t["key"], name, build), **kw)


def static_table(df: pl.DataFrame) -> None:
    """A summary table as static HTML (:mod:`dashboards.links`): a data grid costs the browser ~0.2 s
    to draw here, and ``st.table`` of a styled frame ~0.08 s a table."""
    L.show(L.frame_table(df))


def _method(df: pl.DataFrame, by: tuple[str, ...]) -> pl.DataFrame:
    return df.with_columns(pl.concat_str([pl.col(c) for c in by if c != "task"], separator=" · ").alias("method"))


def small_n_warning(n: pl.Series, what: str) -> None:
    small = int(n.min()) if n.len() else 0
    if n.len() and small < A.SMALL_N:
        st.warning(f"small n: {what} rest on as few as {small} trials (< {A.SMALL_N}); the 95% Wilson intervals "
                   "are wide — read the bounds, not the point estimate")


def kstep_chart(ks: pl.DataFrame) -> alt.FacetChart:
    """Success (%) against k, one curve per method, 95% intervals as error bars; selection ``bar``."""
    base = alt.Chart(ks.to_pandas()).encode(x=alt.X("k:O", title="k (task steps)"), xOffset="method:N",
                                            color=method_color(), detail="method:N")
    pick = alt.selection_point(name="bar", fields=["method", "task", "k"])
    # success falls with k: a curve per method, its points clickable, the interval as error bars
    line = base.mark_line().encode(y=alt.Y("mean_pct:Q", title="success (%)", scale=alt.Scale(domain=[0, 100])))
    bars = base.mark_point(filled=True, size=90).encode(
        y="mean_pct:Q", opacity=alt.condition(pick, alt.value(1.0), alt.value(0.6)),
        tooltip=["method", "task", "k", "n", "successes", alt.Tooltip("mean_pct:Q", format=".1f", title="success (%)"),
                 alt.Tooltip("low_pct:Q", format=".1f", title="95% low (%)"),
                 alt.Tooltip("high_pct:Q", format=".1f", title="95% high (%)")]).add_params(pick)
    err = base.mark_errorbar(ticks=True).encode(y=alt.Y("low_pct:Q", title="success (%)"), y2="high_pct:Q")
    return alt.layer(line, err, bars).properties(height=220, width=260).facet(column=alt.Column("task:N", title="task"))


def kstep_section(t: dict[str, Any], by: tuple[str, ...]) -> None:
    st.subheader("k-step success (95% Wilson interval, n trials)")
    ks = _method(t["kstep"], by)
    small_n_warning(ks["n"], "these rates")
    event = chart(t, "kstep", lambda: kstep_chart(ks), on_select="rerun", key="kstep_chart")
    sel = (event.selection.get("bar") if event is not None and hasattr(event, "selection") else None) or []
    if sel:  # a clicked bar fills the drill-down below
        s = sel[0]
        st.session_state["drill_task"] = s.get("task")
        st.session_state["drill_k"] = int(s.get("k", 1))
        st.session_state["drill_method"] = s.get("method")
    table = ks.with_columns(pl.format("{} [{}, {}]", pl.col("mean_pct").round(1), pl.col("low_pct").round(1),
                                      pl.col("high_pct").round(1)).alias("success (%)"))
    static_table(table.select(*by, "k", "n", "successes", "success (%)"))


def reasons_section(t: dict[str, Any]) -> None:
    st.subheader("Failure reasons")
    st.caption("each failed rollout's first failure reason, its measured numbers shown as … so that one kind of "
               "failure is one bar (hover for a full example; the drill-down below lists them whole)")
    r = t["reasons"]
    if r.height == 0:
        st.caption("no failed rollouts")
        return
    chart(t, "reasons", lambda: fit_x(alt.Chart(r.to_pandas()).mark_bar().encode(
        x=alt.X("count:Q", title="failed rollouts", axis=alt.Axis(tickMinStep=1, format="d")),
        y=alt.Y("failure_reason:N", title=None, sort="-x", axis=alt.Axis(labelLimit=520)),
        color=method_color(), tooltip=["policy", "failure_reason", "count", alt.Tooltip("example", title="e.g.")]
    ).properties(height=28 * r["failure_reason"].n_unique())), width="stretch")


def goal_error_section(t: dict[str, Any]) -> None:
    st.subheader("Goal-prediction error")
    e = t["errors"]
    if e.height == 0:
        st.info("No goal predictions with a true goal in these rollouts (methods without π_hi log none).")
        return
    e = e.with_columns(pl.concat_str(["policy", "checkpoint"], separator=" · ").alias("run"))
    static_table(A.goal_error_summary(e, by=("policy", "checkpoint")))
    if not charts_shown("goal_charts", "goal-error charts: per keypoint and sub-goal, over time, chosen vs best"):
        return
    c1, c2 = st.columns(2)
    chart(t, "error_by_keypoint", lambda: box_chart(A.box_stats(A.goal_errors_long(e), "error_m",
                                                                ["policy", "run", "keypoint"]),
                                                    "keypoint:N", "keypoint", "sampled-goal error (m)"),
          where=c1, width="stretch")
    chart(t, "error_by_subgoal", lambda: box_chart(A.box_stats(e, "mean_error_m", ["policy", "run", "subgoal_index"]),
                                                   "subgoal_index:O", "sub-goal index", "goal error (m)"),
          where=c2, width="stretch")
    shown = A.sample_rows(e, SCATTER_POINTS)
    if shown.height < e.height:
        st.caption(f"scatter plots show a seeded sample of {shown.height} of {e.height} predictions")
    c3, c4 = st.columns(2)
    with c3:
        timed = shown.filter(pl.col("time_to_subgoal_s").is_not_nan())
        if timed.height == 0:
            st.caption("time to the sub-goal: no prediction has a gripper sub-goal of its index to time it against")
        else:
            point_links(chart(t, "error_scatter", lambda: fit_x(scatter(
                timed, "time_to_subgoal_s", "time to the sub-goal (s)", "mean_error_m", "goal error (m)")
                .properties(height=300)), width="stretch", on_select="rerun", key="error_scatter"))
    with c4:
        point_links(chart(t, "chosen_scatter", lambda: chosen_vs_best(shown), width="content", on_select="rerun",
                          key="chosen_scatter"))


def scatter(df: pl.DataFrame, x: str, x_title: str, y: str, y_title: str) -> alt.Chart:
    pick = alt.selection_point(name="pt", fields=["episode_id", "step"])
    # only the columns drawn, picked or shown on hover go to the browser (the frames carry ~16)
    df = df.select(*dict.fromkeys(["episode_id", "step", "path", "subgoal_index", "policy", x, y]))
    return alt.Chart(df.to_pandas()).mark_circle(opacity=0.6, size=40).encode(
        x=alt.X(f"{x}:Q", title=x_title), y=alt.Y(f"{y}:Q", title=y_title), color=method_color(),
        tooltip=["path", "step", "subgoal_index", x, y]).add_params(pick)


def chosen_vs_best(df: pl.DataFrame) -> alt.LayerChart:
    """Equal scales and the diagonal: far above it, π_hi knew a good goal but sampled a bad one."""
    hi = float(max(df["chosen_component_error_m"].max() or 0, df["best_component_error_m"].max() or 0, 0.01)) * 1.05
    scale = alt.Scale(domain=[0, hi], nice=False)
    dots = scatter(df, "best_component_error_m", "best GMM component error (m)", "chosen_component_error_m",
                   "chosen component error (m)").encode(x=alt.X("best_component_error_m:Q", scale=scale,
                                                                title="best GMM component error (m)"),
                                                        y=alt.Y("chosen_component_error_m:Q", scale=scale,
                                                                title="chosen component error (m)"))
    diag = alt.Chart(pl.DataFrame({"a": [0.0, hi]}).to_pandas()).mark_line(color="gray", strokeDash=[4, 4]).encode(
        x="a:Q", y="a:Q")
    return alt.layer(diag, dots).properties(width=300, height=300, title=alt.TitleParams(
        "chosen vs best component (dashed: equal)", anchor="start"))


def point_links(event: object) -> None:
    """Links to the episode view at the step of each selected point."""
    selection = getattr(event, "selection", None) or {}
    for p in (selection.get("pt") or [])[:10]:
        if p.get("episode_id") is not None and p.get("step") is not None:
            step = str(int(p["step"]))
            st.page_link("page_scripts/episodes.py", label=f"open episode {p['episode_id'][:8]}… at step {step}",
                         query_params={"episode": p["episode_id"], "step": step})


def box_chart(stats: pl.DataFrame, x: str, x_title: str, y_title: str) -> alt.LayerChart:
    """Boxes from precomputed quartiles (whiskers min..max), one per run side by side, the median a dark tick."""
    base = alt.Chart(stats.to_pandas()).encode(x=alt.X(x, title=x_title), xOffset="run:N", color=method_color())
    whisker = base.mark_rule().encode(y=alt.Y("min:Q", title=y_title), y2="max:Q")
    box = base.mark_bar(size=14).encode(y="q1:Q", y2="q3:Q", tooltip=["run", "n", "min", "q1", "median", "q3", "max"])
    median = base.mark_tick(color="#222", size=14, thickness=2).encode(y="median:Q", tooltip=["run", "median"])
    return fit_x(alt.layer(whisker, box, median).properties(height=220))


def charts_shown(key: str, label: str) -> bool:
    """A section's diagnostic charts on demand (its table is always shown): drawing every chart of the
    page costs the browser over a second here, so the headline sections draw first."""
    return st.toggle(label, key=key, bind="query-params", help="the table above holds the section's numbers; the charts add the spread "
                     "and click-through to single predictions")


def landing_section(t: dict[str, Any]) -> None:
    st.subheader("Where grasps land (grasp centre at each gripper close)")
    g = t["landings"]
    if g.height == 0:
        st.info("No gripper close with a goal in force in these rollouts (methods without goals log none).")
        return
    st.caption("landing → given goal: execution (π_lo closed away from where it was told) · given → true goal: "
               "the goal (0 for an oracle) · landing → true goal: what the task sees. Click a point to open it.")
    static_table(G.landing_summary(g))
    if not charts_shown("landing_charts", "landing charts: distances per run, landing against the goal's error"):
        return
    g = g.with_columns(pl.concat_str(["policy", "checkpoint"], separator=" · ").alias("run"))
    c1, c2 = st.columns(2)

    def boxes() -> alt.LayerChart:
        long = g.unpivot(["landing_to_given_m", "given_to_true_m", "landing_to_true_m"],
                         index=["episode_id", "policy", "run", "task", "step"], variable_name="distance",
                         value_name="m")
        return box_chart(A.box_stats(long, "m", ["policy", "run", "distance"]), "distance:N", "distance",
                         "distance (m)")

    chart(t, "landing_boxes", boxes, where=c1, width="stretch")
    with c2:
        point_links(chart(t, "landing_scatter", lambda: fit_x(scatter(
            A.sample_rows(g, SCATTER_POINTS), "given_to_true_m", "given goal → true goal (m)", "landing_to_given_m",
            "landing → given goal (m)").properties(height=300)), width="stretch", on_select="rerun",
            key="landing_scatter"))


def attribution_section(t: dict[str, Any], bad_goal_m: float) -> None:
    st.subheader("Bad goal or bad execution? (against the same scene's oracle)")
    a = t["attributed"]
    if a.height == 0:
        st.caption("no task step has both an outcome and goal predictions")
        return
    st.caption("A failed step counts as a **bad goal** when the oracle — the same π_lo on the same scene (task, "
               "eval seed) with the true goals — succeeded at it, as **bad execution** when the oracle failed it "
               f"too; without an oracle, a goal more than the task's precision off is a bad goal (precision from the "
               f"goal-noise oracle curve where one exists, else {bad_goal_m * 100:.0f} cm, set above).")
    counts = T.attribution_counts(a)
    small_n_warning(counts["failed steps"], "these shares")
    static_table(counts)
    if charts_shown("attribution_charts", "attribution chart: each task step's goal error against the threshold"):
        point_links(chart(t, "attribution", lambda: attribution_chart(a, bad_goal_m), width="stretch",
                          on_select="rerun", key="attribution_chart"))
    oracle_pairs(a)


def attribution_chart(a: pl.DataFrame, bad_goal_m: float) -> alt.LayerChart:
    """Each task step's mean goal error as a tick, by step outcome, the bad-goal threshold dashed."""
    pick = alt.selection_point(name="pt", fields=["episode_id", "step"])
    shown = A.sample_rows(a, SCATTER_POINTS).select("episode_id", "path", "policy", "subgoal_index", "step", "goal_error_m",
                                    "attribution", "oracle_path", pl.when(pl.col("success")).then(pl.lit("succeeded"))
                                    .otherwise(pl.lit("failed")).alias("step outcome"))
    dots = alt.Chart(shown.to_pandas()).mark_tick(thickness=4, size=22).encode(
        x=alt.X("goal_error_m:Q", title="mean goal error for the step (m)"),
        y=alt.Y("step outcome:N", title=None), color=method_color(),
        tooltip=["path", "subgoal_index", "step", "goal_error_m", "attribution", "oracle_path"]).add_params(pick)
    rule = alt.Chart(pl.DataFrame({"m": [bad_goal_m]}).to_pandas()).mark_rule(color="#222", strokeDash=[4, 3]).encode(
        x="m:Q", tooltip=[alt.Tooltip("m:Q", title="default bad-goal threshold (m)")])
    return fit_x(alt.layer(dots, rule).properties(height=90))


def oracle_pairs(a: pl.DataFrame) -> None:
    """Every failed step with a prediction, its oracle beside it (links to both, and to both side by side)."""
    failed = a.filter(~pl.col("success")).sort("policy", "task", "seed", "subgoal_index")
    st.markdown(f"**Failed steps and their oracle** ({failed.height}; "
                f"{failed['oracle_episode_id'].is_not_null().sum()} with an oracle rollout"
                f"{'; the first 30 below' if failed.height > 30 else ''})")
    base = st.get_option("server.baseUrlPath") or ""
    rows = []
    for r in failed.head(30).iter_rows(named=True):
        own = L.a(f"{name_of(r['path'])} · task step {r['subgoal_index']}",
                  L.episode_href(base, r["episode_id"], r["step"]))
        if r["oracle_episode_id"] is None:
            oracle, both = L.cell("no oracle rollout of this scene and π_lo"), ""
        else:
            verdict = "succeeded" if r["oracle_success"] else "failed"
            oracle = L.a(f"oracle {name_of(r['oracle_path'])}: {verdict}",
                         L.episode_href(base, r["oracle_episode_id"], r["oracle_step"] or 0))
            both = L.a("side by side", L.episode_href(base, r["episode_id"], r["step"], compare=r["oracle_episode_id"]))
        rows.append([own, L.cell(f"{r['goal_error_m']:.3f}"), L.cell(r["attribution"]), oracle, both])
    if rows:
        L.show(L.table(["failed step", "goal error (m)", "verdict", "the same scene's oracle", ""], rows))


def drill_down(t: dict[str, Any], by: tuple[str, ...]) -> None:
    st.subheader("Episodes behind a bar")
    table = _method(t["table"], by)
    methods, tasks = sorted(table["method"].unique().to_list()), sorted(table["task"].unique().to_list())
    ks = sorted(table["k"].unique().to_list())
    for key, options in (("drill_method", methods), ("drill_task", tasks), ("drill_k", ks)):
        # a value from the URL (a link, a reload, Back) wins when it is one of the options
        if st.session_state.get(key) not in options and str(st.query_params.get(key)) not in map(str, options):
            st.session_state[key] = options[0]
    c = st.columns(4)
    method = c[0].selectbox("method", methods, key="drill_method", bind="query-params")
    task = c[1].selectbox("task", tasks, key="drill_task", bind="query-params")
    k = c[2].selectbox("k", ks, key="drill_k", bind="query-params")
    failed = c[3].radio("show", ["failed", "succeeded"], key="drill_failed", horizontal=True,
                        bind="query-params") == "failed"
    sel = table.filter((pl.col("method") == method) & (pl.col("task") == task) & (pl.col("k") == k)
                       & (pl.col("success") != failed)).sort("episode_id")
    st.caption(f"{sel.height} {'failed' if failed else 'successful'} rollouts of {method} on {task} at k = {k}"
               f"{'; the first 50 below' if sel.height > 50 else ''}; each opens at its failing step")
    base = st.get_option("server.baseUrlPath") or ""
    rows = []
    for r in sel.head(50).iter_rows(named=True):
        step = r["failing_step"] if r["failing_step"] is not None else 0
        rows.append([L.a(r["path"], L.episode_href(base, r["episode_id"], step)), L.cell(step),
                     L.cell(r["failure_reason"] or "—")])
    if rows:
        L.show(L.table(["rollout", "step", "failure reason"], rows))


def main() -> None:
    # the page's settings are bound to the URL (Streamlit drops a default): a link back, a reload or
    # Back from an episode (the lists' links load the page anew) returns to the same view
    ws = workspace()
    header("Failure analysis", ws)
    open_catalog(ws)  # says what is missing (workspace, catalog) and stops the page
    c1, c2 = st.columns(2)
    by = ("policy", "checkpoint", "task") if c1.toggle("split methods by checkpoint", key="by_ckpt", bind="query-params") else ("policy", "task")
    bad_goal_m = c2.number_input("bad-goal threshold without an oracle (m)", 0.001, 1.0, A.BAD_GOAL_M, 0.005,
                                 format="%.3f", key="bad_goal_m", bind="query-params")
    key = (ws.name, catalog_version(ws), by, float(bad_goal_m))  # one version for the tables and the charts
    try:
        t: dict[str, Any] = {**_tables(*key), "key": key}  # key: of every chart's cached spec
    except GhostError as exc:
        show_error(exc)
        return
    n = t["table"]["episode_id"].n_unique() if t["table"].height else 0
    if n == 0:
        st.info("No rollout episodes (kind 'rollout') in the catalog yet. Evaluate a policy with `ghost eval`, "
                "then `ghost index`; the analysis appears here.")
        return
    st.metric("rollouts", n)
    kstep_section(t, by)
    reasons_section(t)
    goal_error_section(t)
    landing_section(t)
    attribution_section(t, float(bad_goal_m))
    drill_down(t, by)
