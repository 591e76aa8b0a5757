"""Splits: a predicate with live counts and a preview, saved as a frozen split; existing splits and their check."""

from __future__ import annotations

import streamlit as st

from dashboards.context import header, open_catalog, show_error, workspace
from ghost_logs.analysis import browse
from ghost_logs.catalog.splits import STRATIFY_COLUMNS, check_split, create_split
from ghost_logs.errors import GhostError

EXAMPLE = "kind = 'teleop' AND success AND task IN ('mug-in-bin', 'plate-in-bin')"


def builder(ws, cat) -> None:
    st.subheader("New split")
    where = st.text_area("predicate (one SQL expression over `episodes`; sub-queries over catalog tables allowed)",
                         key="where", placeholder=EXAMPLE, height=80)
    try:
        prev = browse.preview_split(cat, where)
    except GhostError as exc:
        show_error(exc)
        return
    c = st.columns(3)
    c[0].metric("matching episodes", prev.matched)
    c[1].metric("ok (go into the split)", prev.ok)
    c[2].metric("not ok (left out)", prev.matched - prev.ok)
    for col, (by, df) in zip(st.columns(len(prev.counts)), prev.counts.items(), strict=True):
        with col:
            st.caption(f"by {by}")
            if df.height:  # static tables: no chart or data grid for the browser to load and draw
                st.table(df.to_pandas().set_index(by))
    st.caption(f"first {prev.rows.height} of {prev.ok} ok episodes")
    st.table(prev.rows.to_pandas())
    with st.form("save_split"):
        a, b, c2, d = st.columns(4)
        name = a.text_input("name", key="split_name", placeholder="mug-in-bin-v1")
        val = b.number_input("val fraction", 0.0, 0.95, 0.1, 0.05, key="split_val")
        seed = c2.number_input("seed", 0, 2**31 - 1, 0, key="split_seed")
        strat = d.selectbox("stratify by", [*STRATIFY_COLUMNS, None], key="split_strat",
                            format_func=lambda s: "none" if s is None else s)
        if st.form_submit_button("Save split"):
            try:
                s = create_split(ws, name, where, val_frac=float(val), seed=int(seed), stratify=strat, catalog=cat)
                counts = s.counts  # counted from the entries
                st.success(f"saved split {s.name}: {counts['total']} episodes ({counts['train']} train, "
                           f"{counts['val']} val) → {s.path.name}")
            except GhostError as exc:
                show_error(exc)


def existing(ws) -> None:
    st.subheader("Existing splits")
    df = browse.split_summaries(ws)
    if df.height == 0:
        st.info("No splits yet: type a predicate above and save it, or run `ghost split create`.")
        return
    st.dataframe(df, hide_index=True)
    name = st.selectbox("split", df["name"].to_list(), key="check_name")
    if st.button("check", key="check"):
        try:
            result = check_split(ws, name)
            (st.success if result.ok else st.error)(result.summary())
        except GhostError as exc:
            show_error(exc)


def main() -> None:
    ws = workspace()
    header("Splits", ws)
    cat = open_catalog(ws)
    try:
        builder(ws, cat)
        existing(ws)
    except GhostError as exc:
        show_error(exc)
