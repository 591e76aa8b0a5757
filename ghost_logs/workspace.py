"""Where things live in a workspace and in a training run's folder, and the one resolver that finds
episode files.

The one owner of the layout: every module that reads or writes a workspace's folders
(``episodes/``, ``splits/``, ``runs/``, ``cache/``, ``experiment/``, ``catalog.duckdb``) or a run
folder's files (:class:`RunLayout`) takes the paths from here. Imports nothing of the project but
its errors, so any layer may use it.

Every module finds episode files through :func:`find_episode_files` and turns catalog paths back
into files through :func:`resolve`, so another store (object storage via ``fsspec``) can be added
here without touching the indexer, the catalog or the splits.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from ghost_logs import storage
from ghost_logs.errors import CatalogError

EPISODE_SUFFIX = ".mcap"
ANNOTATIONS_SUFFIX = ".annotations.json"
META_SUFFIX = ".meta.json"
RRD_SUFFIX = ".rrd"  # the Rerun export of an episode
DEFAULT_WORKSPACE = "ghost_workspace"

# A workspace's folders and files (W = the workspace root).
EPISODES_DIR = "episodes"              # W/episodes/**/*.mcap: recordings, imports, rollouts
ROLLOUTS_DIR = "rollouts"              # W/episodes/rollouts/<label>-<tag>/: `ghost eval` output
SPLITS_DIR = "splits"                  # W/splits/<name>.json, its body <name>.<sha256[:16]>.parquet
RUNS_DIR = "runs"                      # W/runs/<run-id>/: see RunLayout
CACHE_DIR = "cache"                    # W/cache/: instruction embeddings, frames/
FRAME_CACHE_DIR = "frames"             # W/cache/frames/: decoded, resized training frames
EXPERIMENT_DIR = "experiment"          # W/experiment/: `ghost experiment` stage markers and report
CATALOG_FILE = "catalog.duckdb"
CATALOG_LOCK_FILE = "catalog.lock"
CATALOG_STEPS_DIR = "catalog.steps"    # W/catalog.steps/steps-<generation>-<id>.duckdb: rows of `steps`

# A run folder's files (R = W/runs/<run-id>).
RUN_CONFIG_FILE = "config.json"        # R/config.json: method, split, configs, status, final numbers
METRICS_FILE = "metrics.parquet"       # R/metrics.parquet: one row per logged step
CHECKPOINTS_DIR = "checkpoints"        # R/checkpoints/step_<N>.pt
CHECKPOINT_GLOB = "step_*.pt"
GOAL_EVAL_DIR = "goal_eval"            # R/goal_eval/<split>-<part>-step<N>.parquet: `ghost eval-goals`
_CHECKPOINT_RE = re.compile(r"^step_(\d+)\.pt$")


def default_workspace() -> Path:
    """``$GHOST_WORKSPACE`` when set, else ``./ghost_workspace``."""
    return Path(os.environ.get("GHOST_WORKSPACE") or DEFAULT_WORKSPACE)


@dataclass(frozen=True)
class Workspace:
    """``root``: the local folder. A workspace on object storage (``remote``, an fsspec URL) keeps
    its episodes there and its catalog, lock and splits in ``root``, a local cache folder
    (:func:`ghost_logs.storage.cache_dir`)."""

    root: Path
    remote: str | None = None

    @classmethod
    def of(cls, root: str | os.PathLike[str] | Workspace | None) -> Workspace:
        if isinstance(root, Workspace):
            return root
        # $GHOST_WORKSPACE may be a URL too
        where = storage.location(root if root is not None else os.environ.get("GHOST_WORKSPACE") or DEFAULT_WORKSPACE)
        if isinstance(where, str):
            return cls(storage.cache_dir(where), remote=where)
        return cls(where)

    @property
    def name(self) -> str:
        """How messages name the workspace: its URL when remote, else its folder."""
        return self.remote or str(self.root)

    @property
    def episodes_location(self) -> storage.Location:
        """``episodes/`` of the workspace: a local folder, or the URL prefix of a remote workspace."""
        return storage.join(self.remote, EPISODES_DIR) if self.remote else self.episodes_dir

    @property
    def episodes_dir(self) -> Path:
        return self.root / EPISODES_DIR

    @property
    def catalog_path(self) -> Path:
        return self.root / CATALOG_FILE

    @property
    def lock_path(self) -> Path:
        return self.root / CATALOG_LOCK_FILE

    @property
    def splits_dir(self) -> Path:
        return self.root / SPLITS_DIR

    @property
    def rollouts_dir(self) -> Path:
        return self.episodes_dir / ROLLOUTS_DIR

    @property
    def runs_dir(self) -> Path:
        return self.root / RUNS_DIR

    @property
    def cache_dir(self) -> Path:
        return self.root / CACHE_DIR

    @property
    def frame_cache_dir(self) -> Path:
        return self.cache_dir / FRAME_CACHE_DIR

    @property
    def experiment_dir(self) -> Path:
        return self.root / EXPERIMENT_DIR

    def run(self, run_id: str) -> RunLayout:
        """The folder of run ``run_id`` (which need not exist yet)."""
        return RunLayout(self.runs_dir / run_id)

    def runs(self) -> list[RunLayout]:
        """Every run folder holding a config file, sorted by folder name."""
        d = self.runs_dir
        return [RunLayout(p.parent) for p in sorted(d.glob(f"*/{RUN_CONFIG_FILE}"))] if d.is_dir() else []

    def key(self, path: Path) -> str:
        """The catalog's name of a file: relative to the workspace when inside it, else absolute.

        The file's own location, not its symlink target: a link ``episodes/l.mcap`` is named
        ``episodes/l.mcap`` wherever it points, so nothing later acts on the target by mistake.
        """
        if isinstance(path, str) and storage.is_url(path):
            return path  # remote objects are named by their URL
        return location_key(self.root, path)

    def resolve(self, key: str) -> Path:
        """Where the catalog's ``key`` is now; a URL key stays a URL (``str``)."""
        if storage.is_url(key):
            return storage.location(key)  # type: ignore[return-value]
        p = Path(key)
        return p if p.is_absolute() else self.root / p


def episode_stem(episode: storage.Location) -> str:
    """``ep.mcap`` -> ``ep``: the name its sidecars and exports share (a path or a URL)."""
    name = storage.name_of(episode)
    return name[: -len(EPISODE_SUFFIX)] if name.endswith(EPISODE_SUFFIX) else name


def annotations_path(episode: storage.Location) -> storage.Location:
    """``ep.mcap`` -> ``ep.annotations.json`` beside it (beside the object, for a URL)."""
    return storage.sibling(episode, episode_stem(episode) + ANNOTATIONS_SUFFIX)


def meta_path(episode: storage.Location) -> storage.Location:
    """``ep.mcap`` -> ``ep.meta.json`` beside it (outcome and metadata corrections)."""
    return storage.sibling(episode, episode_stem(episode) + META_SUFFIX)


def rrd_path(episode: storage.Location) -> storage.Location:
    """``ep.mcap`` -> ``ep.rrd`` beside it: where ``ghost logs view`` writes its Rerun export."""
    return storage.sibling(episode, episode_stem(episode) + RRD_SUFFIX)


def find_remote_objects(ws: Workspace, extra: Iterable[str | os.PathLike[str]] = ()) -> dict[str, storage.Stat]:
    """``{url: Stat}`` of every object under a remote workspace's episodes (and each extra URL
    prefix or object) — episodes and their sidecars alike: one listing per prefix."""
    found: dict[str, storage.Stat] = {}
    for prefix in [str(ws.episodes_location), *(os.fspath(e) for e in extra)]:
        found.update(storage.list_files(prefix, ""))
    return dict(sorted(found.items()))


def episodes_only(listed: dict[str, storage.Stat]) -> dict[str, storage.Stat]:
    """The ``.mcap`` objects of a listing."""
    return {u: st for u, st in listed.items() if u.endswith(EPISODE_SUFFIX)}


def find_remote_episodes(ws: Workspace, extra: Iterable[str | os.PathLike[str]] = ()) -> dict[str, storage.Stat]:
    """``{url: Stat}`` of every ``.mcap`` under a remote workspace's episodes (and each extra URL
    prefix or object): one listing per prefix, no request per object."""
    return episodes_only(find_remote_objects(ws, extra))


def find_episode_urls(url: str) -> list[str]:
    """The episode object ``url`` names, or every ``.mcap`` under the prefix ``url`` (one listing), sorted."""
    if url.endswith(EPISODE_SUFFIX) and storage.stat(url) is not None:
        return [url]
    return sorted(storage.list_files(url, EPISODE_SUFFIX))


def find_episode_files(ws: Workspace, extra: Iterable[str | os.PathLike[str]] = ()) -> list[Path]:
    """Every ``.mcap`` under ``ws/episodes`` (recursively) and under/at each extra path, sorted."""
    found: set[Path] = set()
    roots = [ws.episodes_dir] if ws.episodes_dir.is_dir() else []
    for e in extra:
        p = Path(e)
        if p.is_file():
            found.add(p)
        elif p.is_dir():
            roots.append(p)
        else:
            raise CatalogError(f"{p}: no such file or folder to index; give .mcap files or folders holding them")
    for r in roots:
        found.update(q for q in r.rglob(f"*{EPISODE_SUFFIX}") if q.is_file())
    return sorted(found)


@dataclass(frozen=True)
class RunLayout:
    """A training run's folder ``W/runs/<run-id>/`` and the files in it."""

    root: Path

    @property
    def run_id(self) -> str:
        return self.root.name

    @property
    def config_path(self) -> Path:
        return self.root / RUN_CONFIG_FILE

    @property
    def metrics_path(self) -> Path:
        return self.root / METRICS_FILE

    @property
    def checkpoints_dir(self) -> Path:
        return self.root / CHECKPOINTS_DIR

    def checkpoint_path(self, step: int) -> Path:
        return self.checkpoints_dir / f"step_{step}.pt"

    def checkpoints(self) -> dict[int, Path]:
        """step -> checkpoint file, ascending; files not named ``step_<N>.pt`` are skipped."""
        d = self.checkpoints_dir
        out = {}
        for p in d.glob(CHECKPOINT_GLOB) if d.is_dir() else []:
            m = _CHECKPOINT_RE.match(p.name)
            if m:
                out[int(m.group(1))] = p
        return dict(sorted(out.items()))

    @property
    def goal_eval_dir(self) -> Path:
        return self.root / GOAL_EVAL_DIR

    def goal_eval_path(self, split: str, part: str, step: int) -> Path:
        return self.goal_eval_dir / f"{split}-{part}-step{step}.parquet"

    def goal_eval_files(self) -> list[Path]:
        return sorted(self.goal_eval_dir.glob("*.parquet"))


# --------------------------------------------------------------------------- containment
# Every file the project writes, moves or deletes in a workspace goes through these two checks,
# so a workspace from someone else (symlinks, ``..`` in a catalog row or a split) cannot make a
# command touch anything outside it. Reading through a link is allowed: episode bytes are verified.


def location_key(root: Path, path: Path) -> str:
    """``path`` relative to ``root`` when it lies inside (``..`` folded, the last link not followed),
    else its absolute form. A workspace reached through a symlinked folder still gives relative keys."""
    absolute = Path(os.path.abspath(path))
    try:  # lexically inside: no symlink to resolve (the common case, and a realpath per file is slow)
        return absolute.relative_to(os.path.abspath(root)).as_posix()
    except ValueError:
        pass
    parent_resolved = Path(os.path.realpath(absolute.parent)) / absolute.name
    try:
        return parent_resolved.relative_to(os.path.realpath(root)).as_posix()
    except ValueError:
        return absolute.as_posix()


def contained(ws: Workspace, path: str | os.PathLike[str], what: str, *, under: Path | None = None) -> Path:
    """``path`` when it resolves (every symlink followed, ``os.path.realpath``) inside the workspace
    (or inside ``under``, a folder of it); else :class:`CatalogError` in one line naming both."""
    p = Path(path)
    base = Path(os.path.realpath(under if under is not None else ws.root))
    real = Path(os.path.realpath(p))
    if real != base and base not in real.parents:
        raise CatalogError(
            f"{p}: the {what} resolves to {real}, outside {base}; ghost writes, moves and deletes only "
            "there (give a path inside it, or the workspace that holds the file with --workspace)")
    return p


def not_a_link(path: str | os.PathLike[str], what: str) -> Path:
    """``path`` unless it is a symbolic link: symlinked episodes are indexed and read, never changed."""
    p = Path(path)
    if p.is_symlink():
        raise CatalogError(
            f"{p}: the {what} is a symbolic link (to {os.readlink(p)}); symlinked episodes are read-only "
            "(indexed and read, never deleted, moved or given sidecars) — copy the file into the workspace "
            "to edit it")
    return p


def remote_contained(ws: Workspace, url: str, what: str, *, under: str | None = None) -> str:
    """``url`` when it names an object under the remote workspace (or under ``under``, a prefix of
    it) with no ``.``/``..`` part; else :class:`CatalogError` in one line naming both."""
    base = (under or ws.remote or "").rstrip("/")
    parts = url.split("://", 1)[-1].split("/")
    if not ws.remote or not url.startswith(base + "/") or any(p in ("", ".", "..") for p in parts[1:]):
        raise CatalogError(
            f"{url}: the {what} is not an object under {base or ws.name}; ghost writes, moves and deletes only "
            "there (give the workspace that holds it with --workspace URL)")
    return url


def writable_sidecar(episode: storage.Location, side: storage.Location,
                     workspace: str | os.PathLike[str] | Workspace | None) -> storage.Location:
    """``side`` (a sidecar of ``episode``) when writing it stays inside the workspace: the episode is
    no link and both resolve inside ``workspace`` (without one: inside the episode's own folder).
    A remote episode: both are objects under the workspace's URL (without one: beside the episode)."""
    if isinstance(episode, str):
        ws = Workspace.of(workspace) if workspace is not None else Workspace(Path(), str(storage.sibling(episode, "")).rstrip("/"))
        remote_contained(ws, episode, "episode")
        return remote_contained(ws, str(side), "sidecar")
    not_a_link(episode, "episode")
    ws = Workspace.of(workspace) if workspace is not None else Workspace(episode.parent)
    contained(ws, episode, "episode")
    return contained(ws, side, "sidecar")
