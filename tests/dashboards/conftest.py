"""A small workspace the dashboard tests share: teleop and human demos, rollouts with known outcomes
and goal predictions, an episode without depth, one without sub-goals, a file deleted after indexing."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import pytest

from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode
from ghost_logs.testing.rollouts import RolloutSpec, default_rollout_specs, write_rollouts
from ghost_logs.workspace import Workspace

TELEOP_TASKS = ("mug-in-bin", "plate-on-table", "plate-in-bin")
NUM_TELEOP, NUM_HUMAN = 3, 2
LO = "lo=run-lo@200"  # the π_lo checkpoint GHOST and its oracle share (the runner's `role=run@step` form)
SPECS = [replace(s, checkpoint=f"hi=run-hi@200,{LO}") if s.policy == "ghost" else s
         for s in default_rollout_specs(good="ghost", bad="dp")]
# The oracle (π_lo with the true goals, which it logs as its goal predictions, as the runner does) on
# the scenes of GHOST's failures: it fails
# the first one too (so GHOST's failure there is bad execution) and succeeds on the second (bad goal).
ORACLE_SPECS = [
    RolloutSpec(policy="oracle", checkpoint=LO, task=g.task, seed=g.seed, goal_offset_m=0.0, failure_reason="mug dropped",
                steps_completed=1 if g.task == "mug-in-bin" else 2)
    for g in SPECS if g.policy == "ghost" and not g.success
]
EXTRA_SPECS = [  # the bad-input cases, one rollout each
    RolloutSpec(policy="oracle", checkpoint="", task="mug-in-bin", seed=900, with_depth=False, wrist_camera=True,
                goal_offset_m=0.0),
    RolloutSpec(policy="oracle", checkpoint="", task="mug-in-bin", seed=901, with_subgoals=True),  # file sub-goals
    RolloutSpec(policy="expert", checkpoint="", task="mug-in-bin", seed=902, with_goals=False),  # logs no predictions
    *ORACLE_SPECS,
]


def build_workspace(root: Path) -> Path:
    from ghost_logs.catalog.indexer import index_workspace

    ep = Workspace(root).episodes_dir
    ep.mkdir(parents=True)
    for i in range(NUM_TELEOP):
        write_synthetic_episode(ep / f"teleop{i}.mcap", num_steps=12, seed=i, task=TELEOP_TASKS[i],
                                cameras=default_cameras(32, 24), success=i != 2)
    for i in range(NUM_HUMAN):
        write_synthetic_episode(ep / f"human{i}.mcap", num_steps=12, seed=10 + i, task="mug-on-table", kind="human",
                                embodiment="human-hand", cameras=default_cameras(32, 24))
    write_rollouts(ep, SPECS + EXTRA_SPECS)
    write_synthetic_episode(ep / "deleted.mcap", num_steps=12, seed=50, task="plate-in-bin",
                            cameras=default_cameras(32, 24))
    index_workspace(root)
    (ep / "deleted.mcap").unlink()  # indexed, then gone: the pages must say so
    return root


@pytest.fixture(scope="session")
def template_ws(tmp_path_factory) -> Path:
    return build_workspace(tmp_path_factory.mktemp("dash") / "ws")


@pytest.fixture
def ws(template_ws, tmp_path) -> Path:
    """A private copy (pages may write splits and annotations)."""
    dst = tmp_path / "ws"
    shutil.copytree(template_ws, dst)
    return dst


@pytest.fixture
def empty_ws(tmp_path) -> Path:
    from ghost_logs.catalog.indexer import index_workspace

    root = tmp_path / "empty"
    Workspace(root).episodes_dir.mkdir(parents=True)
    index_workspace(root)
    return root


def _chatter(k: int, kw: dict) -> None:
    """The gripper flips every step from 5 to 11 (as tests/doctor's ROB001 case)."""
    if 5 <= k < 12:
        kw["gripper_closed"] = bool(k % 2)


@pytest.fixture(scope="session")
def findings_ws(tmp_path_factory) -> Path:
    """A clean episode, one `ghost doctor` flags as an error (30 Hz stamps declared as 15 Hz) and one
    with a chattering gripper (steps 5–12) and no outcome, built and indexed as tests/doctor does."""
    from ghost_logs.catalog.indexer import index_workspace
    from tests.doctor.builders import START_NS, EpisodeSpec, write

    root = tmp_path_factory.mktemp("findings") / "ws"
    eps = Workspace(root).episodes_dir
    write(eps / "clean.mcap", EpisodeSpec(num_steps=30))
    write(eps / "fast.mcap", EpisodeSpec(num_steps=30, seed=2, times_ns=[START_NS + k * round(1e9 / 30)
                                                                        for k in range(30)]))
    write(eps / "chatter.mcap", EpisodeSpec(num_steps=30, seed=1, success=None, edit=_chatter))
    index_workspace(root)
    return root
