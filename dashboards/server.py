"""The dashboard's server: Streamlit's app (``app.py``) and the frame route playback reads
(:mod:`dashboards.frames`), in one process. ``ghost dashboard`` runs this file with ``streamlit
run``, which serves an ``st.App`` with uvicorn."""

from __future__ import annotations

import streamlit as st
from starlette.routing import Route

from dashboards.frames import ROUTE, endpoint

app = st.App("app.py", routes=[Route(ROUTE, endpoint, methods=["GET"])])
