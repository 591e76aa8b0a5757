"""The dashboard's server: Streamlit's app (``app.py``) and the frame route playback reads
(:mod:`dashboards.frames`), in one process. ``ghost dashboard`` runs this file with ``streamlit
run``, which serves an ``st.App`` with uvicorn."""

from __future__ import annotations

import streamlit as st
from starlette.routing import Route

from dashboards.frames import endpoint, route_path

# under server.baseUrlPath, as Streamlit's own routes (the command line's flags are loaded by now)
app = st.App("app.py", routes=[Route(route_path(st.get_option("server.baseUrlPath") or ""), endpoint,
                                     methods=["GET"])])
