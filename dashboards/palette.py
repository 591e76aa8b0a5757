"""One colour per method (the rollouts' ``policy``) on every chart of every page.

Colours follow the sorted list of every method the catalog holds, so a method keeps its colour
whatever subset a chart shows; the first ten get Tableau 10, the rest a second cycle of Tableau 20.
"""

from __future__ import annotations

import altair as alt
import streamlit as st

from dashboards.context import catalog_version, workspace

TABLEAU10 = ("#4c78a8", "#f58518", "#54a24b", "#b279a2", "#e45756", "#72b7b2", "#eeca3b", "#ff9da6",
             "#9d755d", "#bab0ac")
MORE = ("#1f77b4", "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5", "#c49c94", "#f7b6d2", "#dbdb8d",
        "#9edae5")


@st.cache_data(max_entries=4, show_spinner=False)
def _methods(root: str, version: tuple[int, int]) -> tuple[str, ...]:
    from dashboards.context import _catalog

    df = _catalog(root).episodes("policy IS NOT NULL AND policy <> ''", columns=["policy"])
    return tuple(sorted(set(df["policy"].to_list())))


def methods() -> tuple[str, ...]:
    ws = workspace()
    return _methods(ws.name, catalog_version(ws)) if ws.catalog_path.is_file() else ()


def colours(names: tuple[str, ...]) -> dict[str, str]:
    """``{method: "#rrggbb"}`` in the order of ``names`` (every method, sorted)."""
    cycle = TABLEAU10 + MORE
    return {n: cycle[i % len(cycle)] for i, n in enumerate(names)}


def method_color(field: str = "policy", title: str = "method", **legend: object) -> alt.Color:
    """The colour encoding of a method column, the same scale on every chart."""
    c = colours(methods())
    return alt.Color(f"{field}:N", title=title, scale=alt.Scale(domain=list(c), range=list(c.values())),
                     legend=alt.Legend(labelLimit=320, **legend))  # type: ignore[arg-type]

# `ghost doctor`'s severities (the episode timeline's finding bands, the Episodes page's column).
SEVERITY_COLOURS = {"error": "#c51b7d", "warn": "#eeca3b", "info": "#bab0ac"}
