"""Runs: checkpoints round-trip, resume continues the same curve, clear errors before training,
the catalog mirrors runs and offline goal evaluations."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from ghost_logs.errors import GhostError, TrainingError
from ghost_logs.workspace import RunLayout, Workspace
from tests.cli.parsers import default_sigint, ghost_env, ghost_script, run_ghost
from tests.training.train_fixtures import TINY_LO, make_workspace, tiny_hi, workspace  # noqa: F401
from training.runs import list_runs, load_checkpoint, load_policy
from training.trainer import train

HI = tiny_hi().to_dict()
FAST = {"eval_every": 2, "save_every": 2, "log_every": 1, "val_max_samples": 8, "action_eval_batches": 1}


def _batch(pol, ws: Path) -> dict[str, torch.Tensor]:
    from training.data import HiDataConfig, HiDataset, collate, split_episodes

    _, eps = split_episodes(ws, "all")
    ds = HiDataset(eps, pol.preprocess, ws, HiDataConfig(), progress=False)
    return collate([ds[i] for i in range(0, len(ds), max(1, len(ds) // 5))])


def test_save_load_gives_bit_identical_outputs(workspace) -> None:  # noqa: F811
    run = train("hi", "all", workspace, steps=2, overrides=HI, train_overrides=FAST, progress=False)
    pol = load_policy(run.name, workspace)
    b = _batch(pol, workspace)
    a = pol.model.predict_goal(b, k=3, generator=torch.Generator().manual_seed(7))
    pol2 = load_policy(run, None)  # by folder, a fresh model object
    c = pol2.model.predict_goal(b, k=3, generator=torch.Generator().manual_seed(7))
    for x, y in ((a.weights, c.weights), (a.means, c.means), (a.sample, c.sample), (a.log_weights, c.log_weights)):
        assert torch.equal(x, y)
    ck = load_checkpoint(run)
    assert ck["split"]["name"] == "all" and len(ck["split"]["manifest_sha256"]) == 64
    assert ck["preprocess"]["image_hw"] == [48, 64] and ck["config"]["d_model"] == 32
    assert RunLayout(run).metrics_path.is_file()
    assert any(r["run_id"] == run.name for r in list_runs(workspace))


@pytest.mark.parametrize("method", ["hi", "dp"])
def test_resume_continues_the_same_curve(workspace, method) -> None:  # noqa: F811
    ov = HI if method == "hi" else TINY_LO
    split = "all" if method == "hi" else "robot"
    full = train(method, split, workspace, steps=4, overrides=ov, train_overrides=FAST, progress=False)
    half = train(method, split, workspace, steps=4, overrides=ov, train_overrides=FAST, until=2, progress=False)
    resumed = train(method, split, workspace, resume=half.name, progress=False)
    assert resumed == half
    a, b = load_checkpoint(full, 4)["model"], load_checkpoint(resumed, 4)["model"]
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    import polars as pl

    m = pl.read_parquet(RunLayout(resumed).metrics_path)
    assert m["step"].to_list() == [1, 2, 3, 4]
    assert m["loss"].to_list() == pl.read_parquet(RunLayout(full).metrics_path)["loss"].to_list()


def _ghost_train_until_interrupted(ws: Path, sets: list[str], steps: int) -> tuple[subprocess.CompletedProcess, Path]:
    """``ghost train`` in its own process group, sent SIGINT (as Ctrl-C in a terminal sends it to the
    group) once its first step is logged; returns its result and the run folder."""
    runs = Workspace(ws).runs_dir
    before = set(runs.iterdir()) if runs.exists() else set()
    cmd = [ghost_script(), "train", "hi", "--split", "all", "-w", str(ws), "--steps", str(steps), "-q", *sets]
    p = subprocess.Popen(cmd, env=ghost_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True, preexec_fn=default_sigint)
    new: list[Path] = []
    while p.poll() is None:
        new = [r for r in runs.iterdir() if r not in before] if runs.exists() else []
        if new and RunLayout(new[0]).metrics_path.is_file():
            os.killpg(p.pid, signal.SIGINT)
            break
        time.sleep(0.02)
    out, err = p.communicate(timeout=300)
    assert len(new) == 1, (out, err)
    return subprocess.CompletedProcess(cmd, p.returncode, out, err), new[0]


@pytest.mark.slow
def test_ctrl_c_checkpoints_and_resume_gives_the_uninterrupted_weights(workspace) -> None:  # noqa: F811
    steps = 12
    fast = {**FAST, "save_every": 1000, "eval_every": 1000}  # no checkpoint but the interrupt's before the end
    sets = [a for k, v in {**HI}.items() for a in ("--set", f"{k}={json.dumps(v)}")]
    sets += [a for k, v in fast.items() for a in ("--train-set", f"{k}={json.dumps(v)}")]
    got, run = _ghost_train_until_interrupted(workspace, sets, steps)
    assert got.returncode == 130, f"the run ended before the interrupt came: {got.stdout} {got.stderr[-2000:]}"
    assert "Traceback" not in got.stderr
    info = json.loads(RunLayout(run).config_path.read_text())
    k = info["last_step"]
    assert info["status"] == "paused" and 1 <= k < steps and list(RunLayout(run).checkpoints()) == [k]
    line = next(x for x in got.stderr.splitlines() if "--resume" in x)
    resume = line.split("`")[1].split()
    assert resume[:4] == ["ghost", "train", "hi", "--resume"] and resume[4] == run.name
    other = run_ghost(*resume[1:], "--split", "robot", cwd=workspace)
    assert other.returncode == 2 and "--split 'robot'" in other.stderr and "'all'" in other.stderr
    assert list(RunLayout(run).checkpoints()) == [k]  # the refusal touched nothing
    done = run_ghost(*resume[1:], "-q", cwd=workspace)
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"finished at step {steps}" in done.stdout
    assert f"ghost eval-goals --run {run.name} --split all" in done.stdout
    assert f"ghost eval --method ghost --hi {run.name}" in done.stdout
    # the uninterrupted run through the same entry point, so both ran under the same process settings
    # (torch's thread count changes the last bits of a reduction; this pytest process may have set it)
    runs = Workspace(workspace).runs_dir
    before = set(runs.iterdir())
    whole = run_ghost("train", "hi", "--split", "all", "-w", str(workspace), "--steps", str(steps), "-q", *sets,
                      cwd=workspace)
    assert whole.returncode == 0, whole.stderr[-2000:]
    (full,) = set(runs.iterdir()) - before
    a, b = load_checkpoint(full, steps)["model"], load_checkpoint(run, steps)["model"]
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name


def test_clear_errors_before_training(tmp_path: Path, workspace) -> None:  # noqa: F811
    with pytest.raises(GhostError, match="no split named 'nope'"):
        train("hi", "nope", workspace, steps=1, overrides=HI, progress=False)
    with pytest.raises(TrainingError, match="no robot episodes"):
        train("lo", "human", workspace, steps=1, overrides=TINY_LO, progress=False)
    with pytest.raises(TrainingError, match="backbone folder"):
        train("hi", "all", workspace, steps=1, overrides={**HI, "backbone": "dinov2", "backbone_path": str(tmp_path / "none")},
              progress=False)
    # a changed episode file: the split refuses
    ws2 = make_workspace(tmp_path / "ws2", robot=2, human=0)
    ep = sorted(Workspace(ws2).episodes_dir.glob("*.mcap"))[0]
    ep.write_bytes(ep.read_bytes() + b"\0")
    with pytest.raises(GhostError, match="changed"):
        train("hi", "robot", ws2, steps=1, overrides=HI, progress=False)


def test_camera_without_depth_is_refused(tmp_path: Path) -> None:
    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.catalog.splits import create_split
    from ghost_logs.log.records import CameraSpec
    from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode

    cams = default_cameras()
    c = cams[1]
    cams[1] = CameraSpec(c.name, c.K, c.width, c.height, c.T_world_optical, has_depth=False, color_format="png")
    Workspace(tmp_path).episodes_dir.mkdir()
    for i in range(2):
        write_synthetic_episode(Workspace(tmp_path).episodes_dir / f"e{i}.mcap", seed=i, cameras=cams)
    index_workspace(tmp_path)
    create_split(tmp_path, "s", "true", val_frac=0.0)
    with pytest.raises(TrainingError, match="camera 'right' has no depth"):
        train("hi", "s", tmp_path, steps=1, overrides=HI, progress=False)
    assert not Workspace(tmp_path).runs_dir.exists()  # nothing half-written


def test_cli_error_is_one_line(workspace, capsys) -> None:  # noqa: F811
    from ghost_logs.cli.main import main

    rc = main(["train", "hi", "--split", "missing", "-w", str(workspace), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len([e for e in err if e.startswith("ghost: error:")]) == 1 and "Traceback" not in "\n".join(err)


def test_eval_goals_fills_the_catalog(workspace, tmp_path: Path) -> None:  # noqa: F811
    import numpy as np

    from ghost_logs.catalog.catalog import Catalog
    from ghost_logs.catalog.indexer import index_workspace
    from training.goals import eval_goals

    ws = tmp_path / "ws"
    shutil.copytree(workspace, ws, ignore=shutil.ignore_patterns("runs", "cache"))
    run = train("hi", "all", ws, steps=2, overrides=HI, train_overrides=FAST, progress=False)
    summary = eval_goals(run.name, "all", ws, part="val", k=3, progress=False)
    with Catalog(ws) as cat:
        runs = cat.runs()
        gp = cat.goal_predictions("policy = $p", {"p": f"offline:{run.name}@2"})
    assert runs["run_id"].to_list() == [run.name] and runs["method"].to_list() == ["hi"]
    assert gp.height == summary.samples > 0
    row = gp.row(0, named=True)
    err = np.linalg.norm(np.array(row["sampled_m"]) - np.array(row["target_m"]), axis=1)
    np.testing.assert_allclose(row["error_m"], err, atol=1e-6)
    assert row["num_components"] == 3 and np.isfinite(row["nll"])
    best = min(np.linalg.norm(np.array(m) - np.array(row["target_m"]), axis=1).mean() for m in row["means_m"])
    assert abs(row["best_component_error_m"] - best) < 1e-6
    # the rows survive a full rebuild of the catalog (the run folder is the truth)
    index_workspace(ws, full=True)
    with Catalog(ws) as cat:
        assert cat.goal_predictions("policy = $p", {"p": f"offline:{run.name}@2"}).height == gp.height


def test_eval_actions_writes_where_the_runs_page_reads(workspace, tmp_path: Path, capsys) -> None:  # noqa: F811
    """``ghost eval-actions``: the hold-still baseline's error against a direct float64 computation
    from the recorded episodes, the numbers in the run's config.json and the catalog's runs mirror."""
    import json

    import numpy as np

    from ghost_logs.catalog.catalog import Catalog
    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.cli.main import main
    from training.data import split_episodes
    from training.frame_cache import load_cached
    from training.preprocess import gripper_state

    ws = tmp_path / "ws"
    shutil.copytree(workspace, ws, ignore=shutil.ignore_patterns("runs", "cache"))
    run = train("lo", "robot", ws, steps=2, overrides=TINY_LO, train_overrides=FAST, progress=False)
    rc = main(["eval-actions", "--run", run.name, "--split", "robot", "--part", "all", "--stride", "1",
               "--max-samples", "100000", "-w", str(ws)])
    assert rc == 0 and "eval-actions" in capsys.readouterr().out
    r = json.loads((run / "config.json").read_text())["evaluations"]["actions"]["robot/all@2"]
    # hold still: the state at t (from the keypoints) repeated over the 16-step chunk, vs the recorded actions
    _, eps = split_episodes(ws, "robot")
    errs = []
    for ep in eps:
        c = load_cached(ws / "cache" / "frames", ep.path, ep.sha256, (48, 64), ("left",))
        act = np.asarray(c.action, np.float64)
        for t in range(ep.num_steps - 1):
            hold = np.asarray(gripper_state(c.keypoints[t]), np.float64)[:3]
            for j in range(t, min(t + 16, ep.num_steps)):
                errs.append(np.linalg.norm(hold - act[j, :3]))
    assert r["samples"] == sum(ep.num_steps - 1 for ep in eps)
    assert abs(r["hold_pos_err_m_median"] - float(np.median(errs))) < 1e-5
    index_workspace(ws)
    with Catalog(ws) as cat:
        cfg = json.loads(cat.runs().filter(cat.runs()["run_id"] == run.name)["config_json"][0])
    assert cfg["evaluations"]["actions"]["robot/all@2"]["policy_pos_err_m_median"] == r["policy_pos_err_m_median"]
    # the Runs page's table of offline evaluations, from the same catalog row
    from ghost_logs.analysis.browse import run_evaluations

    with Catalog(ws) as cat:
        rows = cat.runs().filter(cat.runs()["run_id"] == run.name).to_dicts()
    ev = run_evaluations(rows).filter(metric="hold_pos_err_m_median")
    assert ev["on"].to_list() == ["robot/all@2"] and ev["value"][0] == r["hold_pos_err_m_median"]


def test_mimicplay_planner_then_plan_conditioned_dp(workspace) -> None:  # noqa: F811
    hi = {"hi": tiny_hi().to_dict(), "batch_size": 4, "warmup_steps": 1}
    high = train("mimicplay", "all", workspace, steps=2, overrides=hi, train_overrides=FAST, progress=False)
    low_cfg = {**TINY_LO}
    for k in ("batch_size", "warmup_steps"):
        low_cfg.pop(k)
    low = train("mimicplay", "robot", workspace, steps=2, train_overrides=FAST, progress=False,
                overrides={**hi, "stage": "low", "plan_run": high.name,
                           "low": {**low_cfg, "heatmap_mode": "none", "use_ema": True}})
    planner = load_checkpoint(high)["model"]
    assert load_checkpoint(high)["ema"] is None  # the planner keeps no EMA, as π_hi keeps none
    # bench.plan_probe's input-blind baseline, over every training sample, against numpy on the samples
    from bench.plan_probe import probe
    from training.data import split_episodes
    from training.registry import DataRequest, get_method

    got = probe(str(high), str(workspace), part="train", samples=10_000)
    train_ds, _ = get_method("mimicplay").datasets(load_policy(high, workspace).config,
                                                   DataRequest(split_episodes(workspace, "all")[1], workspace, 5, False))
    still = [np.linalg.norm(np.asarray(x["waypoints"], np.float64) - np.asarray(x["gripper"], np.float64)[None, :3],
                            axis=1).mean() for x in (train_ds[i] for i in range(len(train_ds)))]
    assert got["samples"] == len(still) and got["standing_still_mean_m"] == pytest.approx(np.mean(still), rel=1e-5)
    assert got["top_mode_mean_m"] > 0 and got["plan_dim_std"] > 0
    pol = load_policy(low, workspace)
    for k, v in pol.model.high.state_dict().items():  # the planner stayed frozen through low-level training
        assert torch.equal(v, planner[k]), k
    # the low level (a DP) kept an EMA of its weights, as DP does, and it is what evaluates
    ck = load_checkpoint(low)
    named = list(pol.model.named_parameters())
    assert len(ck["ema"]["shadow_params"]) == len(named)
    for (_, p), s in zip(named, ck["ema"]["shadow_params"], strict=True):
        torch.testing.assert_close(p.detach(), s)
    assert any(not torch.equal(s, ck["model"][n]) for (n, _), s in zip(named, ck["ema"]["shadow_params"], strict=True))
    import polars as pl

    m = pl.read_parquet(RunLayout(low).metrics_path)
    assert "val_action_pos_err_m" in m.columns and m["loss"].is_finite().all()


def test_a_run_with_ema_is_evaluated_with_its_ema_weights(workspace) -> None:  # noqa: F811
    """load_policy (every rollout and offline evaluation) gives the checkpoint's EMA shadow weights,
    not the last raw ones, for a run with use_ema; a run without keeps its raw weights."""
    run = train("lo", "robot", workspace, steps=3, overrides={**TINY_LO, "use_ema": True}, train_overrides=FAST,
                progress=False)
    ck = torch.load(sorted((run / "checkpoints").glob("*.pt"))[-1], map_location="cpu", weights_only=True)
    shadow = ck["ema"]["shadow_params"]
    named = list(load_policy(run).model.named_parameters())
    assert len(named) == len(shadow)
    for (_, p), s in zip(named, shadow, strict=True):
        torch.testing.assert_close(p.detach(), s)
    assert any(not torch.equal(s, ck["model"][n]) for (n, _), s in zip(named, shadow, strict=True))  # not the raw ones
    plain = train("lo", "robot", workspace, steps=1, overrides=TINY_LO, train_overrides=FAST, progress=False)
    ck = torch.load(sorted((plain / "checkpoints").glob("*.pt"))[-1], map_location="cpu", weights_only=True)
    assert ck["ema"] is None
    for name, p in load_policy(plain).model.named_parameters():
        torch.testing.assert_close(p.detach(), ck["model"][name])


def test_a_slim_export_loads_the_ema_weights_in_float16(workspace, tmp_path: Path) -> None:  # noqa: F811
    """`ghost runs export`: the copy loads (as a run folder) with the EMA weights rounded to float16,
    SHA256SUMS holds each file's hash, and an existing folder is refused."""
    import hashlib

    from training.run_export import export_run

    run = train("lo", "robot", workspace, steps=2, overrides={**TINY_LO, "use_ema": True}, train_overrides=FAST,
                progress=False)
    out = export_run(run, tmp_path / "slim", dtype="float16")
    ck = load_checkpoint(run)
    named = list(load_policy(out).model.named_parameters())
    for (_, p), s in zip(named, ck["ema"]["shadow_params"], strict=True):
        assert torch.equal(p.detach(), s.to(torch.float16).to(torch.float32))
    slim = load_checkpoint(out)
    assert slim["optimizer"] is None and slim["ema"] is None and slim["method"] == "lo"
    for line in (out / "SHA256SUMS").read_text().splitlines():
        digest, name = line.split("  ")
        assert hashlib.sha256((out / name).read_bytes()).hexdigest() == digest
    assert json.loads((out / "config.json").read_text())["exported"]["weights"] == "ema"
    with pytest.raises(TrainingError, match="exists"):
        export_run(run, out)
    assert not list(tmp_path.glob(".slim.tmp-*"))
    from ghost_logs import storage

    def drop(local, url, *a, **k):  # an upload that fails: the error's "kept at" must be true
        raise storage.failure(url, "uploading", ConnectionError("reset"))

    with pytest.MonkeyPatch.context() as m:
        m.setattr(storage, "_put", drop)
        with pytest.raises(TrainingError, match="the whole export is kept at") as e:
            export_run(run, "memory://ghost-test/slim")
    file_kept = Path(str(e.value).split("the local copy is kept at ", 1)[1].split(";", 1)[0])
    folder_kept = Path(str(e.value).split("the whole export is kept at ", 1)[1].split(" (", 1)[0])
    assert file_kept.is_file() and (folder_kept / "SHA256SUMS").is_file()
    shutil.rmtree(folder_kept.parent)
