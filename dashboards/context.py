"""What every page shares: the workspace it serves, its catalog (one per process), cache keys, notices.

The workspace comes from ``ghost dashboard -w W`` (passed to the app as ``--workspace W`` after
Streamlit's own arguments), else ``$GHOST_WORKSPACE``, else the default workspace.
"""

from __future__ import annotations

import argparse
import os
import sys

import streamlit as st

from ghost_logs import storage
from ghost_logs.errors import GhostError
from ghost_logs.workspace import Workspace, default_workspace


def workspace() -> Workspace:
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("--workspace", "-w")
    args, _ = parser.parse_known_args(sys.argv[1:])
    root = args.workspace or os.environ.get("GHOST_WORKSPACE") or default_workspace()
    where = storage.location(root)
    if isinstance(where, str):  # a remote workspace: its catalog in the local cache, episodes read by URL
        return Workspace.of(where)
    return Workspace(where.expanduser().resolve())


@st.cache_resource(show_spinner=False)
def _catalog(root: str):  # noqa: ANN202 - ghost_logs.catalog.Catalog (thread-safe, one per process)
    from ghost_logs.catalog.catalog import Catalog

    return Catalog(root)


@st.cache_resource(max_entries=8, show_spinner=False)
def cached_view(root: str, version: tuple[int, int], episode_id: str):  # noqa: ANN201 - EpisodeView
    """One :class:`EpisodeView` per episode and catalog version, shared by the pages and the frame route."""
    from ghost_logs.analysis.episode_view import EpisodeView

    return EpisodeView(_catalog(root), episode_id)


def catalog_version(ws: Workspace) -> tuple[int, int]:
    """Changes whenever ``ghost index`` replaces the catalog: the key of every cached table."""
    st_ = ws.catalog_path.stat()
    return st_.st_ino, st_.st_mtime_ns


def open_catalog(ws: Workspace):  # noqa: ANN201 - Catalog
    """The workspace's catalog, or a page-wide notice saying what is missing (and the page stops)."""
    if not ws.remote and not ws.root.is_dir():  # a remote one without its cache folder: told to index below
        st.error(f"Workspace {ws.root} does not exist. Start the dashboard with `ghost dashboard -w WORKSPACE` "
                 "on a folder made by `ghost sim record` / `ghost ingest` and `ghost index`.")
        st.stop()
    if not ws.catalog_path.is_file():
        st.error(f"Workspace {ws.name} has no catalog yet. Build it with `ghost index --workspace {ws.name}`.")
        st.stop()
    cat = _catalog(ws.name)
    try:
        cat.meta()
    except GhostError as exc:
        st.error(str(exc))
        st.stop()
    return cat


def header(title: str, ws: Workspace) -> None:
    st.title(title)
    st.caption(f"workspace `{ws.name}`")


def show_error(exc: BaseException) -> None:
    """A GhostError's one-line message (what, where, what to do), never a traceback."""
    st.error(str(exc))
