"""Eval seeds: prefix-stable, a different stream from recording's, refused when a training
episode in the catalog used one."""

from __future__ import annotations

import pytest

from ghost_logs.errors import TrainingError
from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode
from ghost_logs.workspace import Workspace
from training.eval.seeds import check_held_out, eval_seeds


def test_seeds_are_prefix_stable_and_not_recordings():
    from sim.record import episode_seeds

    a, b = eval_seeds(7, 5), eval_seeds(7, 12)
    assert b[:5] == a and len(set(b)) == 12
    assert not set(eval_seeds(0, 50)) & set(episode_seeds(0, 50))
    with pytest.raises(TrainingError):
        eval_seeds(-1, 3)


def test_a_seed_used_by_a_training_episode_is_refused(tmp_path):
    seeds = eval_seeds(3, 4)
    ep = Workspace(tmp_path).episodes_dir
    ep.mkdir()
    write_synthetic_episode(ep / "demo.mcap", num_steps=8, seed=seeds[0] + 1, task="mug-in-bin",
                            cameras=default_cameras(16, 12))
    check_held_out(tmp_path, seeds)  # disjoint: fine (and the workspace got indexed)
    assert Workspace(tmp_path).catalog_path.exists()
    write_synthetic_episode(ep / "demo2.mcap", num_steps=8, seed=seeds[2], task="plate-in-bin",
                            cameras=default_cameras(16, 12))
    with pytest.raises(TrainingError, match=f"seed {seeds[2]}"):
        check_held_out(tmp_path, seeds)


def test_an_unreadable_episode_blinds_the_check_and_is_refused(tmp_path):
    ep = Workspace(tmp_path).episodes_dir
    ep.mkdir()
    (ep / "broken.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(TrainingError, match="cannot be read"):
        check_held_out(tmp_path, eval_seeds(3, 2))


def test_a_duplicate_episode_does_not_blind_the_check(tmp_path):
    import shutil

    seeds = eval_seeds(5, 3)
    ep = Workspace(tmp_path).episodes_dir
    ep.mkdir()
    write_synthetic_episode(ep / "demo.mcap", num_steps=8, seed=seeds[1], task="mug-in-bin",
                            cameras=default_cameras(16, 12))
    shutil.copy(ep / "demo.mcap", ep / "copy.mcap")  # the same episode twice: one is a duplicate row
    check_held_out(tmp_path, [s + 1 for s in seeds])  # disjoint seeds: the duplicate does not block
    with pytest.raises(TrainingError, match=f"seed {seeds[1]}"):
        check_held_out(tmp_path, seeds)  # and the copied demo's own seed is still refused
