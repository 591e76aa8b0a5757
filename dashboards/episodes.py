"""Episodes: a faceted table of the catalog, and the episode view (cameras with calibrated overlays,
timeline, GMM predictions for rollouts, sub-goal annotation, a second episode side by side, Rerun export).

Query parameters ``?episode=<id>&step=<k>&compare=<id>`` open an episode at a step, optionally with
a second one beside it (the failure page links here); the URL follows the slider.
"""

from __future__ import annotations

import datetime as _dt
import tempfile
from pathlib import Path

import polars as pl
import streamlit as st

from dashboards import shortcuts
from dashboards.context import cached_view, catalog_version, header, open_catalog, show_error, workspace
from dashboards.episode_step import step_view
from ghost_logs.analysis import browse, findings
from ghost_logs.analysis.episode_view import EpisodeView
from ghost_logs.errors import GhostError
from ghost_logs.storage import name_of
from ghost_logs.workspace import rrd_path

# Rows the table sends a page: 1,000 rows of 17 columns are ~350 kB the browser parses before the page
# is idle (~0.4 s here); the pages beyond are one number away, the filters narrow them.
TABLE_ROWS = 200
FILTER_FACETS = ("task", "kind", "embodiment", "source", "status", "outcome", "variant", "policy")


def _to_url(name: str, value: str | None) -> None:
    """The URL (and the session's copy of it) holds ``name=value``; None removes it."""
    st.session_state[f"_url_{name}"] = value
    if value is None:
        st.query_params.pop(name, None)
    else:
        st.query_params[name] = value


@st.cache_data(max_entries=4, show_spinner=False)
def _facet_values(root: str, version: tuple[int, int]) -> tuple[dict[str, list[str]], tuple[int, int]]:
    from dashboards.context import _catalog

    cat = _catalog(root)
    lengths = cat.episodes(columns=["num_steps"])["num_steps"].drop_nulls()
    return browse.facet_values(cat), ((int(lengths.min()), int(lengths.max())) if lengths.len() else (0, 0))


@st.cache_data(max_entries=16, show_spinner=False)
def _table(root: str, version: tuple[int, int], flt: browse.EpisodeFilter) -> pl.DataFrame:
    from dashboards.context import _catalog

    return browse.episode_table(_catalog(root), flt)


@st.cache_data(max_entries=4, show_spinner=False)
def _quality(root: str, version: tuple[int, int]) -> tuple[pl.DataFrame, pl.DataFrame]:
    """Per-episode worst severity and quality score, and every finding's (episode_id, rule, severity)."""
    from dashboards.context import _catalog

    cat = _catalog(root)
    return findings.episode_quality(cat), cat.query("findings", columns=["episode_id", "rule", "severity"])


# The sidebar's filter widgets and the values they keep while hidden: with an episode open the list is
# folded and so are its filters (their dozen widgets cost the browser ~0.2 s of every episode view);
# Streamlit forgets a widget's value when it is not drawn, so the values live on under this key.
KEPT = "_filters_kept"


def _kept(key: str, default=None):  # noqa: ANN001, ANN202 - a widget's value
    """The value of filter widget ``key``: its own while drawn, else the one kept from when it was."""
    return st.session_state.get(key, st.session_state.get(KEPT, {}).get(key, default))


def _restore(key: str) -> bool:
    """Before filter widget ``key`` is drawn again: give it its kept value. True when it has one (then
    the widget must not be given a default too)."""
    kept = st.session_state.get(KEPT, {})
    if key not in st.session_state and key in kept:
        st.session_state[key] = kept[key]
    return key in st.session_state


def _keep(*keys: str) -> None:
    st.session_state[KEPT] = {**st.session_state.get(KEPT, {}), **{k: st.session_state[k] for k in keys
                                                                   if k in st.session_state}}


def findings_filter(rules: list[str], shown: bool = True) -> findings.FindingsFilter:
    """The sidebar's facet by `ghost doctor`'s findings (severities and rules; with or without);
    not ``shown``: the kept values, no widgets."""
    keys = ("find_sev", "find_rule", "find_having")
    if shown:
        sb = st.sidebar
        sb.header("Doctor findings")
        for k in keys:
            _restore(k)
        sb.multiselect("severity", list(findings.SEVERITIES), key="find_sev")
        sb.multiselect("rule", rules, key="find_rule", disabled=not rules,
                       help=None if rules else "no episode has findings")
        sb.radio("keep episodes", ["with such findings", "without such findings"], key="find_having",
                 horizontal=True, disabled=not (_kept("find_sev") or _kept("find_rule")))
        _keep(*keys)
    sev, picked = list(_kept("find_sev", [])), [r for r in _kept("find_rule", []) if r in rules]
    having = _kept("find_having", "with such findings")
    return findings.FindingsFilter(severities=sev, rules=picked, having=having == "with such findings")


def filters(values: dict[str, list[str]], lengths: tuple[int, int], shown: bool = True) -> browse.EpisodeFilter:
    """The sidebar's facets, length and date range; not ``shown``: the kept values and a line saying
    which are active."""
    sb = st.sidebar
    facets = [f for f in FILTER_FACETS if values.get(f)]
    lo, hi = lengths
    kept = st.session_state.get(KEPT, {})
    if "length" in kept:  # kept from before a re-index: within this catalog's bounds (a slider refuses others)
        a, b = (max(lo, min(hi, int(x))) for x in kept["length"])
        st.session_state[KEPT] = {**kept, "length": (a, b)}
    if shown:
        sb.header("Filter")
        for f in facets:
            _restore(f"facet_{f}")
            sb.multiselect(f, values[f], key=f"facet_{f}")
        if hi > lo:
            sb.slider("length (steps)", lo, hi, **({} if _restore("length") else {"value": (lo, hi)}), key="length")
        sb.date_input("recorded between", **({} if _restore("dates") else {"value": ()}), key="dates")
        _keep(*(f"facet_{f}" for f in facets), "length", "dates")
    chosen = {f: [v for v in _kept(f"facet_{f}", []) if v in values[f]] for f in facets}
    flt = browse.EpisodeFilter(values=chosen)
    if hi > lo:
        flt.min_steps, flt.max_steps = (int(x) for x in _kept("length", (lo, hi)))
    dates = _kept("dates", ())
    if isinstance(dates, tuple) and len(dates) == 2:
        flt.date_from, flt.date_to = dates
    elif isinstance(dates, _dt.date):
        flt.date_from = dates
    if not shown:
        dated = isinstance(dates, _dt.date) or (isinstance(dates, tuple) and len(dates) == 2)
        active = [f for f, v in chosen.items() if v] + (["length"] if hi > lo and (flt.min_steps, flt.max_steps)
                                                          != (lo, hi) else []) + (["date"] if dated else [])
        sb.caption(f"Filters: {', '.join(active) if active else 'none'} active. They narrow the episode list; "
                   "show the list to change them.")
    return flt


def table_page(shown: pl.DataFrame) -> pl.DataFrame:
    """The rows of the table's current page (:data:`TABLE_ROWS` a page, by path), page 1 when the
    filters left fewer pages than the one chosen."""
    pages = max(1, -(-shown.height // TABLE_ROWS))
    if not 1 <= st.session_state.get("table_page", 1) <= pages:
        st.session_state["table_page"] = 1
    return shown.slice((st.session_state.get("table_page", 1) - 1) * TABLE_ROWS, TABLE_ROWS)


def list_and_counts(table: pl.DataFrame, shown: pl.DataFrame, page: pl.DataFrame):  # noqa: ANN201 - selection event
    """The facet counts and the table (one page of :data:`TABLE_ROWS` rows). Drawn only while the
    list is shown, which it is not with an episode open: a 10,000-row table costs the browser
    seconds before the episode view."""
    counts = browse.facet_counts(table, ("task", "kind", "embodiment", "status", "outcome"))
    counts["worst severity"] = findings.severity_counts(table).rename({"worst severity": "value"})
    for col, (facet, df) in zip(st.columns(len(counts)), counts.items(), strict=True):
        with col:
            st.caption(facet)
            # static tables: six data grids cost the browser more than the table below
            st.table(df.rename({"value": facet}).to_pandas().set_index(facet))
    pages = max(1, -(-shown.height // TABLE_ROWS))
    if pages > 1:
        c1, c2 = st.columns([1, 3])
        c1.number_input(f"page (of {pages:,})", 1, pages, key="table_page")
        first = (st.session_state["table_page"] - 1) * TABLE_ROWS
        c2.caption(f"episodes {first + 1:,}–{min(first + TABLE_ROWS, shown.height):,} of {shown.height:,} (by path); "
                   "the filters narrow the list, the counts above are for all of them")
    # keyed by page: a row picked on one page is not a pick on the next
    return st.dataframe(page, hide_index=True, on_select="rerun", selection_mode="single-row",
                        key=f"table-p{st.session_state.get('table_page', 1)}",
                        column_config={"duration_s": st.column_config.NumberColumn("duration (s)", format="%.1f"),
                                       "num_steps": st.column_config.NumberColumn("steps"),
                                       "worst_severity": st.column_config.TextColumn(
                                           "worst finding", help="`ghost doctor`'s worst severity"),
                                       "quality_score": st.column_config.NumberColumn(
                                           "quality", format="%.2f", help="0.5^errors × 0.9^warnings "
                                           "(distinct rules); 1 = clean")})


def episode_list(ws) -> tuple[str | None, list[str], dict[str, str]]:
    """The table and facet counts; returns the chosen episode id and the ids and labels offered."""
    version = catalog_version(ws)
    values, lengths = _facet_values(ws.name, version)
    if not any(values.values()):
        st.info("The catalog has no episodes yet. Record some (`ghost sim record`) or import them (`ghost ingest`), "
                "then run `ghost index`.")
        return None, [], {}
    quality, found = _quality(ws.name, version)
    # no key: its default follows the URL, so opening an episode folds the list (and its filters) away
    show = st.toggle("show the episode list, its filters and facet counts", value=not st.query_params.get("episode"))
    flt = filters(values, lengths, shown=show)
    table = findings.with_findings(_table(ws.name, version, flt), quality, found,
                                   findings_filter(findings.rule_ids(found), shown=show))
    st.subheader(f"{table.height} episodes")
    shown = table.select("path", "status", "kind", "embodiment", "task", "variant", "policy", "outcome",
                         "worst_severity", "quality_score", "steps_completed", "steps_total", "num_steps",
                         "duration_s", "recorded_at", "reason", "episode_id")
    page = table_page(shown)  # before the page box: a page the filters left out is reset first
    event = list_and_counts(table, shown, page) if show else None
    url = st.query_params.get("episode")
    if url != st.session_state.get("_url_episode"):  # a link or a typed URL: the selection follows it
        st.session_state["_url_episode"] = url
        st.session_state["open_episode"] = url
    rows = event.selection.rows if event is not None and hasattr(event, "selection") else []
    picked_row = page["episode_id"][rows[0]] if rows and rows[0] < page.height else None
    if picked_row != st.session_state.get("_table_pick"):  # a row clicked in the table
        st.session_state["_table_pick"] = picked_row
        if picked_row is not None:
            st.session_state["open_episode"] = picked_row
    opts = page.filter(pl.col("episode_id").is_not_null())
    ids = opts["episode_id"].to_list()
    labels = dict(zip(ids, opts["path"].to_list(), strict=True))
    current = st.session_state.get("open_episode")
    if current and current not in labels:
        labels[current] = current
        ids.insert(0, current)
    pick = st.selectbox("Open episode", [None, *ids], format_func=lambda i: "—" if i is None else labels.get(i, i),
                        key="open_episode")
    if pick != url:
        _to_url("episode", pick)
        st.session_state["step"] = 0  # a new episode opens at its start (the slider owns the URL's step)
        st.query_params.pop("compare", None)
        if pick is not None:
            st.rerun()  # the list folds away (its toggle's default follows the URL) before the view is drawn
    return pick, ids, labels


def episode_view(ws, cat, episode_id: str, ids: list[str], labels: dict[str, str]) -> None:
    try:
        view = cached_view(ws.name, catalog_version(ws), episode_id)
    except GhostError as exc:
        show_error(exc)
        return
    r = view.row
    st.header(f"{r['task']} · {r['kind']} · {name_of(r['path'])}")
    # names (embodiment, policy) go in a caption: a metric cuts a long value ("aloha-r…")
    st.caption(f"embodiment {r['embodiment']} · policy {r['policy'] or '—'} · source {r['source'] or '—'}")
    cols = st.columns(4)
    outcome = "success" if r["success"] else ("failure" if r["success"] is False else "unknown")
    for col, (label, value) in zip(cols, [("steps", r["num_steps"]), ("duration (s)", f"{r['duration_s'] or 0:.1f}"),
                                          ("outcome", outcome),
                                          ("task steps", f"{r['steps_completed']}/{r['steps_total']}")], strict=True):
        col.metric(label, value)
    if r["failure_reason"]:
        st.warning(f"failure reason: {r['failure_reason']}")
    for what in view.missing():
        st.info(f"This episode has {what}.")
    findings_table(view)
    if view.num_steps == 0:
        return
    other = compare_pick(ws, episode_id, ids, labels)
    shortcuts.install()
    step_view(ws, view, other, refresh=lambda: (cached_view.clear(), _table.clear()))
    rrd_export(view)


def findings_table(view: EpisodeView) -> None:
    """`ghost doctor`'s findings of the episode (also bands on the timeline), or a one-line caption."""
    f = view.findings
    if not f.height:
        st.caption("doctor: no findings in this episode")
        return
    worst = f["severity"][0]
    st.caption(f"doctor: {f.height} finding{'s' * (f.height != 1)}, worst {worst} — bands on the timeline; "
               "`ghost doctor` on the file tells more (docs/doctor.md)")
    steps = pl.when(pl.col("first_step").is_null()).then(pl.lit("whole episode")).otherwise(
        pl.format("{}–{}", "first_step", "last_step"))
    st.dataframe(f.select("rule", "severity", steps.alias("steps"), "value", "expected", "message",
                          pl.col("fix").alias("what to do")), hide_index=True, key="findings",
                 height=min(35 * (f.height + 1) + 3, 250))


def compare_pick(ws, episode_id: str, ids: list[str], labels: dict[str, str]) -> EpisodeView | None:
    """The second episode of the side-by-side view (``?compare=<id>`` in the URL), or None."""
    url = st.query_params.get("compare")
    if url != st.session_state.get("_url_compare"):
        st.session_state["_url_compare"] = url
        st.session_state["compare"] = url
    options = [None, *[i for i in ids if i != episode_id]]
    if st.session_state.get("compare") not in options:
        options.insert(1, st.session_state["compare"])
    pick = st.selectbox("Side by side with", options, key="compare",
                        format_func=lambda i: "—" if i is None else labels.get(i, i))
    if pick != url:
        _to_url("compare", pick)
    if pick is None:
        return None
    try:
        return cached_view(ws.name, catalog_version(ws), pick)
    except GhostError as exc:
        show_error(exc)
        return None


def rrd_export(view: EpisodeView) -> None:
    if st.button("Export .rrd for Rerun", key="rrd"):
        # imported on the click only: the Rerun SDK's import costs ~2 s, every first episode view paid it
        from ghost_logs.analysis.episode_view import sidecar_annotations
        from ghost_logs.log.rerun_view import export_rrd

        try:
            with tempfile.TemporaryDirectory(prefix="ghost-rrd-") as tmp:  # nothing left in the workspace
                out = Path(tmp) / name_of(rrd_path(view.path))
                export_rrd(view.path, out, annotations=sidecar_annotations(view.path))
                st.session_state["_rrd_export"] = (view.episode_id, out.read_bytes(), out.name)
        except GhostError as exc:
            show_error(exc)
    got = st.session_state.get("_rrd_export")
    if got and got[0] == view.episode_id:
        st.download_button(f"download {got[2]} ({len(got[1]) / 1e6:.1f} MB)", got[1], file_name=got[2], key="rrd_dl")
        st.caption(f"open it with `rerun {got[2]}`, or write it yourself: `ghost logs view {view.row['path']}`")


def main() -> None:
    ws = workspace()
    header("Episodes", ws)
    cat = open_catalog(ws)
    try:
        episode_id, ids, labels = episode_list(ws)
        if episode_id:
            st.divider()
            episode_view(ws, cat, episode_id, ids, labels)
    except GhostError as exc:
        show_error(exc)
