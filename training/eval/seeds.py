"""Held-out evaluation seeds.

Trial ``i`` of ``ghost eval --seed S`` runs the episode seed
``SeedSequence([S, EVAL_STREAM]).spawn(N)[i]`` (a uint32): prefix-stable (asking for more trials
keeps the first ones, so an interrupted or extended evaluation resumes), and a different stream
from ``ghost sim record --seed S``, so the same command seed does not replay a demonstration.
Disjointness is still checked, not assumed: :func:`check_held_out` refuses any eval seed that an
episode of another kind in the catalog was recorded with, or a relabelled rollout (training data) was.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ghost_logs import storage
from ghost_logs.errors import TrainingError
from ghost_logs.workspace import Workspace

EVAL_STREAM = 0x6576616C  # "eval"
MAX_SEED = 2**32 - 1


def eval_seeds(seed: int, trials: int) -> list[int]:
    """Episode seeds of ``trials`` trials of one eval command seed."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise TrainingError(f"eval seed {seed!r} is not valid: use an integer from 0 to {MAX_SEED}")
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise TrainingError(f"trials must be a positive integer, got {trials!r}")
    ss = np.random.SeedSequence([seed, EVAL_STREAM])
    return [int(c.generate_state(1)[0]) for c in ss.spawn(trials)]


def check_held_out(workspace: str | Path, seeds: list[int]) -> None:
    """Refuse seeds that a non-rollout episode in the workspace catalog used (any task: a layout
    drawn from the same seed is the same draw). Indexes the workspace first, so every episode
    file on disk is seen, not only those of the last ``ghost index``."""
    from ghost_logs.catalog.catalog import Catalog
    from ghost_logs.catalog.indexer import index_workspace

    ws = storage.location(workspace)
    if Workspace.of(ws).remote or Workspace.of(ws).episodes_dir.is_dir():  # a remote one: its listing
        index_workspace(ws)
    if not Workspace.of(ws).catalog_path.exists():
        return  # no episodes at all: nothing was trained here
    with Catalog(ws) as cat:
        # relabelled rollouts (`ghost relabel`) are training data too: their seeds are not held out
        used = cat.episodes("(kind IS DISTINCT FROM 'rollout' OR relabelled_from IS NOT NULL) AND seed IS NOT NULL",
                            columns=["seed", "path", "kind"])
        # An episode file the catalog cannot decode has no known seed: the check would be blind to it.
        # A duplicate (same episode_id as an indexed episode, kept out of every split) is not blind:
        # it is that episode again, whose seed is in `used`.
        blind = cat.episodes("kind IS NULL AND duplicate_of IS NULL", columns=["path", "reason"])
    if blind.height:
        raise TrainingError(
            f"{blind.height} episode file(s) in {ws} cannot be read, so their seeds are unknown and held-out eval seeds "
            f"cannot be checked (first: {blind['path'][0]}: {blind['reason'][0]}); repair or move them "
            "(`ghost logs check`, `ghost logs recover`) and rerun"
        )
    by_seed = {int(s): p for s, p in zip(used["seed"].to_list(), used["path"].to_list(), strict=True)}
    clash = [s for s in seeds if s in by_seed]
    if clash:
        raise TrainingError(
            f"{len(clash)} eval seed(s) were used by training episodes in {ws} (seed {clash[0]}: {by_seed[clash[0]]}); "
            "evaluate with another --seed"
        )
