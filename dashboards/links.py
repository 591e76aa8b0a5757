"""Plain HTML tables for the pages' summaries and lists, and links into the episode view.

A list of failures is one element, not a Streamlit element per link (30 rows of three
``st.page_link`` in columns cost the browser ~0.2 s to draw here), and a summary table is one
``st.html`` element, not ``st.table`` of a pandas Styler (the failure page's four cost ~0.3 s).
Links open in the same tab, so Back returns to the list."""

from __future__ import annotations

import html
from collections.abc import Sequence
from urllib.parse import urlencode

import polars as pl


def under_base(base_url_path: str, path: str) -> str:
    """``path`` (absolute, e.g. ``/`` or ``/ghost/frames``) under Streamlit's ``server.baseUrlPath``
    (empty unless served under a prefix), as Streamlit's own pages and routes are."""
    base = base_url_path.strip("/")
    return f"/{base}{path}" if base else path


def episode_href(base_url_path: str, episode_id: str, step: int | None = None, compare: str | None = None) -> str:
    """The Episodes page's URL for ``episode_id`` at ``step`` (beside ``compare``)."""
    query = {"episode": episode_id, **({"step": str(int(step))} if step is not None else {}),
             **({"compare": compare} if compare else {})}
    return f"{under_base(base_url_path, '/')}?{urlencode(query)}"


def a(text: str, href: str) -> str:
    """An escaped link; it opens in this tab (a plain link's default: st.html's sanitiser keeps no
    ``target`` but ``_blank``), so it is a full page load and Back returns."""
    return f'<a href="{html.escape(href, quote=True)}">{html.escape(text)}</a>'


def table(header: Sequence[str], rows: Sequence[Sequence[str]], numeric: Sequence[bool] = ()) -> str:
    """An HTML table; cells are HTML already (escape text with :func:`cell`, links with :func:`a`);
    ``numeric`` columns are right-aligned."""
    num = list(numeric) + [False] * (len(header) - len(numeric))
    head = "".join(f'<th{_num(n)}>{html.escape(h)}</th>' for h, n in zip(header, num, strict=True))
    body = "".join("<tr>" + "".join(f"<td{_num(n)}>{c}</td>" for c, n in zip(r, num, strict=False)) + "</tr>"
                   for r in rows)
    return f'<table class="ghost-links"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def _num(numeric: bool) -> str:
    return ' class="num"' if numeric else ""


def cell(text: object) -> str:
    return html.escape(str(text))


def frame_table(df: pl.DataFrame, decimals: int = 4) -> str:
    """A data frame as an HTML :func:`table`: floats to ``decimals`` places, nulls as "—", numbers
    right-aligned."""
    numeric = [df.schema[c].is_numeric() for c in df.columns]

    def fmt(v: object) -> str:
        if v is None:
            return "—"
        return f"{v:.{decimals}f}" if isinstance(v, float) else str(v)

    return table(df.columns, [[cell(fmt(v)) for v in row] for row in df.iter_rows()], numeric)


def show(table_html: str) -> None:
    """Put a :func:`table` on the page as HTML (``st.html``: no Markdown pass, which costs the browser
    far more on a table of links), styled as Streamlit's own static tables."""
    import streamlit as st

    st.html(f"<style>{STYLE}</style>{table_html}")


# scoped to these tables (st.html's style applies to the whole page); greys that read on either theme
STYLE = (".ghost-links{border-collapse:collapse;font-size:0.9rem;margin-bottom:1rem}"
         ".ghost-links th,.ghost-links td{border-bottom:1px solid rgba(128,128,128,0.3);padding:0.25rem 0.75rem;"
         "text-align:left}.ghost-links th{font-weight:600;opacity:0.75}.ghost-links .num{text-align:right}")
