"""The learned methods, built from trained runs: ``ghost``, ``oracle``, ``dp``, ``mimicplay``."""

from __future__ import annotations

from functools import lru_cache
from typing import Any

from ghost_logs.errors import TrainingError
from training.eval.config import RolloutConfig
from training.eval.methods import ExpertPolicy, NoopPolicy, Policy


def build_policy(method: str, runs: dict[str, str], workspace: str, cfg: RolloutConfig) -> Policy:
    """The method's policy, its checkpoints loaded (cached per process)."""
    if method == "expert":
        return ExpertPolicy(name="expert")
    if method == "noop":
        return NoopPolicy(name="noop")
    raise TrainingError(f"method {method!r} needs the trained policies, which this build cannot load yet")


@lru_cache(maxsize=8)
def _load(run: str, workspace: str, device: str) -> Any:
    from training.runs import load_policy

    return load_policy(run, workspace, device=device)
