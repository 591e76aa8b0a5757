"""The rollout runner against the simulator's own success checks: the scripted expert through the
runner succeeds, a do-nothing policy never does, crashes are failed episodes, an interrupted
evaluation resumes, and what is logged is what the catalog and the report read."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import polars as pl
import pytest

from ghost_logs.catalog.catalog import Catalog
from ghost_logs.log.reader import EpisodeReader
from ghost_logs.log.records import GoalPrediction
from ghost_logs.workspace import Workspace
from training.eval.config import EvalSpec
from training.eval.evaluate import evaluate
from training.eval.runner import RolloutJob, run_rollout
from training.live.policy import Decision, GoalTracker
from training.policies.expert import ExpertPolicy

TASKS = ["mug-in-bin", "plate-on-table", "plate-in-bin", "mug-on-table"]


@pytest.mark.slow
def test_expert_through_the_runner_succeeds_and_noop_never(tmp_path, small):
    ex = evaluate(EvalSpec("expert", rollout=small), TASKS, 2, 5, tmp_path, progress=False)
    rate = ex.success_rate
    assert len(ex.results) == 8 and rate >= 0.95, [r.failure_reason for r in ex.results if not r.success]
    noop = evaluate(EvalSpec("noop", rollout=replace(small, max_steps=40)), TASKS[:2], 2, 5, tmp_path, progress=False)
    assert noop.success_rate == 0.0
    assert all(r.failure_reason.startswith("no grasp") for r in noop.results)
    # The catalog holds them as rollout episodes with the sim's per-step outcomes.
    with Catalog(tmp_path) as cat:
        eps = cat.episodes("kind = 'rollout'", columns=["episode_id", "policy", "seed", "success", "steps_completed"])
        outs = cat.outcomes(columns=["episode_id", "subgoal_index", "success"])
    assert eps.height == 12
    assert sorted(eps.filter(pl.col("policy") == "expert")["seed"].to_list()) == sorted(r.seed for r in ex.results)
    ok = eps.filter(pl.col("success"))["episode_id"]
    got = outs.filter(pl.col("episode_id").is_in(ok.implode()))
    assert got.filter(pl.col("success")).height == 2 * ok.len()  # grasp and place, each once


@dataclass
class GoalStub(ExpertPolicy):
    """Oracle-shaped: the expert acts; every 8 steps it "predicts" the tracker's true goal + 1 cm in x."""

    uses_goals: bool = True

    def act(self, obs, goals: GoalTracker) -> Decision:
        d = super().act(obs, goals)
        if obs.step % 8 == 0 and goals.current is not None:
            g = goals.current.keypoints + np.array([0.01, 0.0, 0.0])
            d.goal = GoalPrediction(step=0, subgoal_index=0, weights=np.array([0.7, 0.3]),
                                    means=np.stack([g, g + 0.05]), sampled=g)
        return d


def test_goal_predictions_carry_the_true_next_subgoal(tmp_path, small):
    from ghost_logs.catalog.indexer import index_workspace

    job = RolloutJob("oracle", "plate-in-bin", 77, 0, str(Workspace(tmp_path).episodes_dir / "r.mcap"), cfg=small)
    r = run_rollout(job, policy=GoalStub(name="stub"))
    assert r.success
    index_workspace(tmp_path)
    with Catalog(tmp_path) as cat:
        gp = cat.goal_predictions(columns=["step", "subgoal_index", "error_m", "target_m"]).sort("step")
    assert gp.height >= 5
    assert np.allclose(np.stack(gp["error_m"].to_numpy()), 0.01, atol=1e-6)
    idx = gp["subgoal_index"].to_list()
    # grasp, then release (then possibly the final pose, if the rollout runs on until the place holds)
    assert idx == sorted(idx) and idx[0] == 0 and idx[-1] >= 1


@dataclass
class Crashy(ExpertPolicy):
    """The expert until step 5, then a crash of the kind given by ``how``."""

    how: str = "raise"

    def act(self, obs, goals):
        d = super().act(obs, goals)
        if obs.step == 5:
            if self.how == "raise":
                raise RuntimeError("boom")
            d.action = np.full(10, np.nan)
        return d


class UnstableEnv:
    """A SimEnv whose physics blows up at step 3."""

    def __init__(self, env):
        self.env = env

    def __getattr__(self, name):
        return getattr(self.env, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.env.close()

    def step(self, a):
        if self.env.step_index == 3:
            raise FloatingPointError("MuJoCo warning: Nan, Inf or huge value in QACC")
        return self.env.step(a)


@pytest.mark.parametrize("how,reason", [("raise", "policy error: RuntimeError: boom"),
                                        ("nan", "policy error: non-finite action"),
                                        ("sim", "sim instability: FloatingPointError")])
def test_a_crash_is_a_failed_episode_with_its_reason(tmp_path, small, how, reason):
    from training.eval.runner import make_env

    job = RolloutJob("expert", "mug-in-bin", 3, 0, str(tmp_path / "c.mcap"), cfg=small)
    env = UnstableEnv(make_env(job)) if how == "sim" else None
    r = run_rollout(job, env=env, policy=ExpertPolicy(name="expert") if how == "sim" else Crashy(name="x", how=how))
    assert not r.success and r.failure_reason.startswith(reason)
    with EpisodeReader(r.path) as rd:
        rec = rd.record
        assert rec.status == "complete" and rec.info.kind == "rollout"
        assert rec.outcome.failure_reason.startswith(reason)
        assert rec.num_steps == (4 if how == "sim" else 6)


def test_an_interrupted_evaluation_resumes_without_repeating(tmp_path, small, monkeypatch):
    cfg = replace(small, max_steps=20)
    first = evaluate(EvalSpec("noop", rollout=cfg), ["mug-in-bin"], 2, 9, tmp_path, progress=False, index=False)
    done = [r.path for r in first.results]
    mtimes = {p: __import__("os").stat(p).st_mtime_ns for p in done}
    # a rollout killed mid-episode leaves only its .partial file behind
    from pathlib import Path

    Path(done[1]).rename(done[1] + ".partial")
    calls = []
    import training.eval.evaluate as E

    real = E.run_rollout
    monkeypatch.setattr(E, "run_rollout", lambda job: calls.append(job.trial) or real(job))
    again = evaluate(EvalSpec("noop", rollout=cfg), ["mug-in-bin"], 3, 9, tmp_path, progress=False, index=False)
    assert sorted(calls) == [1, 2] and again.resumed == 1
    assert __import__("os").stat(done[0]).st_mtime_ns == mtimes[done[0]]
    assert not Path(done[1] + ".partial").exists() and Path(done[1]).exists()
    assert [r.seed for r in again.results][:2] == [r.seed for r in first.results]


def test_two_labels_of_one_evaluation_are_two_sets_of_episodes(tmp_path, small):
    """The same method, checkpoint, task and seeds under two labels: both land in the catalog as ok
    rollouts (before, the second's ids equalled the first's and the index called one a duplicate)."""
    cfg = replace(small, max_steps=10)
    for label in ("expert", "expert-again"):
        evaluate(EvalSpec("expert", rollout=cfg, label=label), ["mug-in-bin"], 1, 5, tmp_path, progress=False)
    with Catalog(tmp_path) as cat:
        eps = cat.episodes("kind = 'rollout'", columns=["episode_id", "status", "duplicate_of"])
    assert eps.height == 2 and eps["episode_id"].n_unique() == 2
    assert eps["status"].to_list() == ["ok", "ok"] and eps["duplicate_of"].is_null().all()
