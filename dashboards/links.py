"""Links into the episode view as plain HTML: a list of failures is one table element, not a
Streamlit element per link (30 rows of three ``st.page_link`` in columns cost the browser ~0.2 s
to draw here). The links open in the same tab, so Back returns to the list."""

from __future__ import annotations

import html
from collections.abc import Sequence
from urllib.parse import urlencode


def episode_href(base_url_path: str, episode_id: str, step: int | None = None, compare: str | None = None) -> str:
    """The Episodes page's URL for ``episode_id`` at ``step`` (beside ``compare``), under Streamlit's
    ``server.baseUrlPath`` as its own pages are."""
    base = base_url_path.strip("/")
    query = {"episode": episode_id, **({"step": str(int(step))} if step is not None else {}),
             **({"compare": compare} if compare else {})}
    return f"/{base}/?{urlencode(query)}" if base else f"/?{urlencode(query)}"


def a(text: str, href: str) -> str:
    """An escaped link that opens in this tab."""
    return f'<a href="{html.escape(href, quote=True)}" target="_self">{html.escape(text)}</a>'


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """An HTML table; cells are HTML already (escape text with :func:`cell`, links with :func:`a`)."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="ghost-links"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def cell(text: object) -> str:
    return html.escape(str(text))


def show(table_html: str) -> None:
    """Put a :func:`table` on the page as HTML (``st.html``: no Markdown pass, which costs the browser
    far more on a table of links), styled as Streamlit's own static tables."""
    import streamlit as st

    st.html(f"<style>{STYLE}</style>{table_html}")


# scoped to these tables (st.html's style applies to the whole page); greys that read on either theme
STYLE = (".ghost-links{border-collapse:collapse;font-size:0.9rem;margin-bottom:1rem}"
         ".ghost-links th,.ghost-links td{border-bottom:1px solid rgba(128,128,128,0.3);padding:0.25rem 0.75rem;"
         "text-align:left}.ghost-links th{font-weight:600;opacity:0.75}")
