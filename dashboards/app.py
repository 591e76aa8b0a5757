"""The GHOST dashboard: ``ghost dashboard [-w W]`` serves this with Streamlit.

One module per page (``episodes``, ``splits``, ``failures``, ``runs``), each run by its script under
``page_scripts/`` — not ``pages/``: Streamlit routes the first visit of a fresh server to ``/runs``
straight to that folder's script, past ``st.navigation`` (no wide layout, file names as the menu).
Every page reads the catalog through ``ghost_logs`` functions only.
"""

from __future__ import annotations

import streamlit as st

st.set_page_config(page_title="GHOST", layout="wide")
PAGES = [
    st.Page("page_scripts/episodes.py", title="Episodes", icon=":material/movie:", default=True),
    st.Page("page_scripts/splits.py", title="Splits", icon=":material/content_cut:"),
    st.Page("page_scripts/failures.py", title="Failure analysis", icon=":material/troubleshoot:"),
    st.Page("page_scripts/runs.py", title="Runs", icon=":material/monitoring:"),
]
st.navigation(PAGES).run()
