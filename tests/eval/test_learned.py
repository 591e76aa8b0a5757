"""The learned methods through the runner, from real (tiny, briefly trained) runs on recorded sim
demos: the policies get the inputs they were trained on, the rollouts carry their checkpoints,
goal predictions and per-level inference times, and a run of the wrong kind is refused."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import polars as pl
import pytest

from ghost_logs.errors import TrainingError

TINY_LO = {"image_size": [36, 48], "cameras": ["left", "right", "wrist"], "feature_dim": 8, "num_kp": 4,
           "encoder_width": 8, "down_dims": [16, 32], "step_embed_dim": 16, "num_inference_steps": 2, "batch_size": 4,
           "warmup_steps": 1}
TINY_HI = {"pre": {"cameras": ["left", "right"], "image_hw": [36, 48], "patch_px": 12, "max_depth_m": 1.5,
                   "depth_cameras": ["left", "right"]},
           "vit_width": 16, "d_model": 32, "layers": 1, "heads": 2, "pos_dim": 16, "batch_size": 4, "warmup_steps": 1}
TRAIN = {"eval_every": 1000, "save_every": 1000, "val_max_samples": 8, "action_eval_batches": 1}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.catalog.splits import create_split
    from sim.record import RecordJob, record_episodes
    from training.trainer import train

    ws = tmp_path_factory.mktemp("learned")
    record_episodes(RecordJob("mug-in-bin", "robot", 2, 1, ws, width=48, height=36), progress=False)
    index_workspace(ws)
    create_split(ws, "robot", "kind = 'teleop'", val_frac=0.5, seed=0)
    runs = {}
    for name, method, over in (("lo", "lo", TINY_LO), ("dp", "dp", TINY_LO), ("hi", "hi", TINY_HI),
                               ("mp-high", "mimicplay", {"hi": TINY_HI, "batch_size": 4})):
        runs[name] = train(method, "robot", ws, steps=2, overrides=over, train_overrides=TRAIN, progress=False).name
    from training.policies.mimicplay.config import MimicPlayConfig

    low = {**MimicPlayConfig().low.to_dict(), **TINY_LO}
    over = {"hi": TINY_HI, "batch_size": 4, "stage": "low", "plan_run": runs["mp-high"], "low": low}
    runs["mp"] = train("mimicplay", "robot", ws, steps=2, overrides=over, train_overrides=TRAIN, progress=False).name
    return ws, runs


@pytest.mark.slow
def test_ghost_dp_and_oracle_roll_out_from_their_runs(trained, small):
    from ghost_logs.catalog.catalog import Catalog
    from training.eval.config import EvalSpec
    from training.eval.evaluate import evaluate

    ws, runs = trained
    cfg = replace(small, width=48, height=36, max_steps=20)
    specs = [EvalSpec("ghost", {"hi": runs["hi"], "lo": runs["lo"]}, rollout=cfg),
             EvalSpec("oracle", {"lo": runs["lo"]}, rollout=cfg), EvalSpec("dp", {"run": runs["dp"]}, rollout=cfg),
             EvalSpec("mimicplay", {"run": runs["mp"]}, rollout=cfg)]
    for spec in specs:
        s = evaluate(spec, ["mug-in-bin"], 1, 3, ws, progress=False)
        assert len(s.results) == 1
        assert "policy error" not in s.results[0].failure_reason, s.results[0].failure_reason
    with Catalog(ws) as cat:
        eps = cat.episodes("kind = 'rollout'", columns=["episode_id", "policy", "checkpoint", "extra_json", "num_steps"])
        gp = cat.goal_predictions(columns=["episode_id", "step", "weights", "target_m"])
    assert sorted(eps["policy"]) == ["dp", "ghost", "mimicplay", "oracle"]
    ck = dict(zip(eps["policy"], eps["checkpoint"], strict=True))
    assert ck["ghost"] == f"hi={runs['hi']}@2,lo={runs['lo']}@2" and ck["dp"] == f"run={runs['dp']}@2"
    import json

    extra = {p: json.loads(x) for p, x in zip(eps["policy"], eps["extra_json"], strict=True)}
    for p in ("ghost", "oracle", "dp"):
        n = int(eps.filter(pl.col("policy") == p)["num_steps"][0])  # executed steps + the final observation
        assert n - 1 > cfg.action_horizon, n  # long enough to re-plan: the check below always runs
        # re-plans every action_horizon (8) executed steps: one low-level call per started chunk
        assert int(extra[p]["lo_calls"]) == -(-(n - 1) // cfg.action_horizon), (p, n, extra[p]["lo_calls"])
        assert float(extra[p]["lo_ms_per_step"]) > 0
    assert float(extra["ghost"]["hi_ms_per_step"]) > 0 and extra["ghost"]["hi_calls"] == extra["ghost"]["lo_calls"]
    assert float(extra["dp"]["hi_ms_per_step"]) == 0
    assert float(extra["mimicplay"]["hi_ms_per_step"]) > 0  # its planner, once per chunk
    assert ck["mimicplay"] == f"run={runs['mp']}@2,plan={runs['mp-high']}"
    ghost_id = eps.filter(pl.col("policy") == "ghost")["episode_id"][0]
    g = gp.filter(pl.col("episode_id") == ghost_id)
    assert g.height == int(extra["ghost"]["hi_calls"]) and g["target_m"].null_count() == 0
    assert all(len(w) == min(5, len(w)) and sum(w) <= 1 + 1e-4 for w in g["weights"].to_list())
    assert np.all(np.diff(g["step"].to_numpy()) == cfg.action_horizon)


def test_a_run_of_the_wrong_kind_is_refused(trained):
    from training.eval.config import RolloutConfig
    from training.eval.learned import build_policy

    ws, runs = trained
    with pytest.raises(TrainingError, match="must be a 'hi' run"):
        build_policy("ghost", {"hi": runs["lo"], "lo": runs["lo"]}, str(ws), RolloutConfig())
    with pytest.raises(TrainingError, match="must be a 'dp' run"):
        build_policy("dp", {"run": runs["lo"]}, str(ws), RolloutConfig())
    with pytest.raises(TrainingError, match="stage-'high' planner"):
        build_policy("mimicplay", {"run": runs["mp-high"]}, str(ws), RolloutConfig())


@pytest.mark.slow
def test_an_action_horizon_beyond_the_runs_chunk_is_refused(trained):
    from tests.cli.parsers import run_ghost
    from training.runs import load_policy

    ws, runs = trained
    before = set(ws.glob("episodes/rollouts/*"))  # the other tests' rollouts (the runs are shared)
    for method, run in (("dp", runs["dp"]), ("mimicplay", runs["mp"])):
        cfg = load_policy(run, ws).config
        chunk = getattr(cfg, "low", cfg).horizon
        got = run_ghost("eval", "--method", method, "--run", run, "--task", "mug-in-bin", "--trials", "1", "-w", str(ws),
                        "--action-horizon", str(chunk + 1), "-q", cwd=ws)
        assert got.returncode == 2 and f"--action-horizon {chunk + 1}" in got.stderr, got.stderr[-2000:]
        assert f"chunks of {chunk} actions" in got.stderr and "Traceback" not in got.stderr
    assert set(ws.glob("episodes/rollouts/*")) == before  # refused before any rollout


def test_goal_noise_oracle_gives_pi_lo_goals_displaced_by_x(trained, small):
    """The logged true goal minus the goal π_lo was given has norm X at every keypoint of every
    prediction (read back from the catalog); X = 0 is the plain oracle's evaluation (its folder)."""
    import json

    from ghost_logs.catalog.catalog import Catalog
    from training.eval.config import EvalSpec
    from training.eval.evaluate import evaluate
    from training.eval.report import report_table

    ws, runs = trained
    cfg = replace(small, width=48, height=36, max_steps=20)
    plain = EvalSpec("oracle", {"lo": runs["lo"]}, rollout=cfg)
    zero = EvalSpec("oracle", {"lo": runs["lo"]}, rollout=replace(cfg, goal_noise_m=0.0))
    noisy = EvalSpec("oracle", {"lo": runs["lo"]}, rollout=replace(cfg, goal_noise_m=0.02))
    assert zero.tag("c") == plain.tag("c") != noisy.tag("c") and zero.label == "oracle"
    assert noisy.label == "oracle-noise0.02"
    sums = {spec.label: evaluate(spec, ["mug-in-bin"], 1, 5, ws, progress=False) for spec in (zero, noisy)}
    folders = {label: s.folder for label, s in sums.items()}
    with Catalog(ws) as cat:
        eps = cat.episodes("kind = 'rollout' AND policy = 'oracle' AND seed IS NOT NULL", columns=["episode_id", "path", "extra_json"])
        gp = cat.goal_predictions(columns=["episode_id", "subgoal_index", "sampled_m", "target_m"])
    for label, x in (("oracle", 0.0), ("oracle-noise0.02", 0.02)):
        ids = [e for e, p in zip(eps["episode_id"], eps["path"], strict=True) if folders[label].name in p]
        g = gp.filter(pl.col("episode_id").is_in(ids))
        assert g.height >= 2 and g["target_m"].null_count() == 0
        d = np.array(g["target_m"].to_list(), dtype=np.float64) - np.array(g["sampled_m"].to_list(), dtype=np.float64)
        np.testing.assert_allclose(np.linalg.norm(d, axis=2), x, atol=1e-5)  # float32 messages
        np.testing.assert_allclose(d, np.repeat(d[:, :1], 4, axis=1), atol=1e-5)  # one rigid offset per goal
    extra = [json.loads(x) for x, p in zip(eps["extra_json"], eps["path"], strict=True) if folders["oracle-noise0.02"].name in p]
    assert [e["goal_noise_m"] for e in extra] == ["0.02"]
    rep = report_table(ws, "policy = 'oracle'")
    assert 0.02 in rep["goal_noise_m"].to_list()
    with pytest.raises(TrainingError, match="goal_noise_m"):
        replace(cfg, goal_noise_m=float("nan"))
    with pytest.raises(TrainingError, match="no true goals"):
        EvalSpec("dp", {"run": runs["dp"]}, rollout=replace(cfg, goal_noise_m=0.01))
    # the bench's curve over the same two levels resumes these rollouts and tabulates their outcomes
    from bench.goal_noise import curve, markdown

    rows = curve(runs["lo"], str(ws), ("mug-in-bin",), (0.0, 0.02), trials=1, eval_seed=5, rollout=cfg, progress=False)
    assert [(r["goal_noise_m"], r["n"]) for r in rows] == [(0.0, 1), (0.02, 1)]
    assert [r["successes"] for r in rows] == [int(sums[x].results[0].success) for x in ("oracle", "oracle-noise0.02")]
    assert "| mug-in-bin | 0.02 |" in markdown(rows)


def test_hi_replan_gripper_predicts_again_only_after_the_gripper_changed(trained, small):
    """With ``hi_replan="gripper"`` a GHOST rollout logs a goal prediction at its first chunk and a
    later one only at a chunk start after the logged gripper state changed since the last; per-chunk
    re-planning logs one at every chunk start."""
    from ghost_logs.catalog.catalog import Catalog
    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.workspace import Workspace
    from training.eval.config import EvalSpec
    from training.eval.evaluate import evaluate

    ws, runs = trained
    for mode in ("chunk", "gripper"):
        cfg = replace(small, width=48, height=36, max_steps=40, hi_replan=mode)
        s = evaluate(EvalSpec("ghost", {"hi": runs["hi"], "lo": runs["lo"]}, rollout=cfg, label=f"ghost-{mode}"),
                     ["mug-in-bin"], 1, 11, ws, progress=False, index=False)
        index_workspace(ws)
        with Catalog(ws) as cat:
            eid = cat.episodes("path = $p", {"p": Workspace(ws).key(s.results[0].path)}, columns=["episode_id"])[0, 0]
            pred = cat.goal_predictions("episode_id = $e", {"e": eid}, columns=["step"])["step"].sort().to_list()
            closed = cat.steps("episode_id = $e", {"e": eid}, columns=["step", "gripper_closed"]).sort("step")
        starts = list(range(0, min(closed.height, cfg.max_steps), cfg.action_horizon))  # chunks that acted
        if mode == "chunk":
            assert pred == starts
            continue
        g = closed["gripper_closed"].to_list()
        assert pred[0] == 0 and set(pred) <= set(starts)
        for a, b in zip(pred, [*pred[1:], None], strict=True):  # between two predictions the gripper changed
            if b is not None:
                assert len(set(g[max(a - 1, 0):b + 1])) == 2, (a, b, g)
        if len(set(g)) == 1:  # never changed: one prediction for the whole rollout
            assert pred == [0]


def test_hi_replan_is_validated_and_keeps_the_default_tag():
    from training.eval.config import EvalSpec, RolloutConfig

    with pytest.raises(TrainingError, match="hi_replan"):
        RolloutConfig(hi_replan="sometimes")
    base = EvalSpec("ghost", {"hi": "a", "lo": "b"}, rollout=RolloutConfig())
    held = EvalSpec("ghost", {"hi": "a", "lo": "b"}, rollout=RolloutConfig(hi_replan="gripper"))
    assert base.tag("x") != held.tag("x")
