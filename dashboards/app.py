"""The GHOST dashboard: ``ghost dashboard [-w W]`` serves this with Streamlit.

One module per page (``episodes``, ``splits``, ``failures``, ``runs``), each run by its script under
``pages/``; every page reads the catalog through ``ghost_logs`` functions only.
"""

from __future__ import annotations

import streamlit as st

st.set_page_config(page_title="GHOST", layout="wide")
PAGES = [
    st.Page("pages/episodes.py", title="Episodes", icon=":material/movie:", default=True),
    st.Page("pages/splits.py", title="Splits", icon=":material/content_cut:"),
    st.Page("pages/failures.py", title="Failure analysis", icon=":material/troubleshoot:"),
    st.Page("pages/runs.py", title="Runs", icon=":material/monitoring:"),
]
st.navigation(PAGES).run()
