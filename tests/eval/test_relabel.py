"""``ghost relabel`` on a short noop rollout: the replay reproduces the logged keypoints, every
step gets the expert's label (read back with mcap_ros2's decoder), the labels are not the executed
actions, and from step k's state the label moves the gripper toward the true next sub-goal more
than the executed action does (measured in the simulator, float64)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ghost_logs.errors import TrainingError
from ghost_logs.log.reader import EpisodeReader
from ghost_logs.log.records import EpisodeInfo

TASK = "mug-in-bin"


def _decoded(path: Path, topic: str) -> list[object]:
    with open(path, "rb") as f:
        return [ros for *_, ros in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[topic])]


def _action(ros: object) -> np.ndarray:
    return np.concatenate([ros.position_m, ros.rotation_6d, [ros.gripper_opening_m]])


@pytest.fixture(scope="module")
def relabelled(tmp_path_factory):
    from tests.eval.conftest import SMALL
    from training.eval.config import EvalSpec
    from training.eval.evaluate import evaluate
    from training.eval.relabel import relabel

    ws = tmp_path_factory.mktemp("relabel")
    s = evaluate(EvalSpec("noop", rollout=replace(SMALL, max_steps=12)), [TASK], 1, 11, ws, progress=False)
    src = Path(s.results[0].path)
    [res] = relabel([str(src)], ws)
    return ws, src, res


def test_replay_holds_and_every_step_gets_the_experts_label(relabelled):
    from ghost_logs.catalog.catalog import Catalog
    from training.eval.relabel import REPLAY_TOL_M, relabel
    from training.eval.report import report_table

    ws, src, res = relabelled
    assert not res.refused, res.refused
    assert res.replay_error_m <= REPLAY_TOL_M and res.path is not None and res.path != src
    with EpisodeReader(src) as r:
        n, executed, src_id = r.num_steps, r.trajectory()["action"], r.record.episode_id
    labels = np.stack([_action(m) for m in _decoded(res.path, "/action/expert")])
    assert res.steps == n == len(labels) and np.isfinite(labels).all()
    assert [m.data for m in _decoded(res.path, "/intervention")] == [False] * n
    np.testing.assert_array_equal(np.stack([_action(m) for m in _decoded(res.path, "/action")]), executed[:-1])
    assert not np.allclose(labels[:-1], executed[:-1], atol=1e-6)  # the noop holds still; the expert does not
    with EpisodeReader(res.path) as r:
        assert r.record.info.kind == "rollout" and r.record.info.extra["relabelled_from"] == src_id
    with Catalog(ws) as cat:
        row = cat.episodes("relabelled_from IS NOT NULL", columns=["path", "has_expert_action", "has_intervention"])
    assert row.height == 1 and row["has_expert_action"][0] and not row["has_intervention"][0]
    assert report_table(ws)["n"].to_list() == [1]  # the copy is training data, not a second trial
    again = relabel([str(src)], ws)
    assert again[0].existed and again[0].path == res.path


def test_the_label_moves_the_gripper_toward_the_true_next_subgoal(relabelled):
    from sim.config import EpisodeConfig
    from sim.env import SimEnv
    from sim.model import SceneConfig

    ws, src, res = relabelled
    with EpisodeReader(src) as r:
        executed, seed = r.trajectory()["action"], int(r.record.info.seed)
    with EpisodeReader(res.path) as r:
        labels = r.actions("/action/expert")
        goals = sorted(r.subgoals(), key=lambda sg: sg.step)
    k = 2
    goal = next(sg for sg in goals if sg.step > k).keypoints[3].astype(np.float64)
    after = {}
    for name, a in (("label", labels[k]), ("executed", executed[k])):
        cfg = EpisodeConfig(scene=SceneConfig(width=48, height=36, render=False))
        with SimEnv(TASK, seed, "robot", cfg, render=False) as env:  # as the runner builds it, without images
            env.reset()
            for t in range(k):
                env.step(executed[t])
            obs = env.step(a)
            after[name] = float(np.linalg.norm(np.asarray(obs.true_keypoints, dtype=np.float64)[3] - goal))
    assert after["label"] < after["executed"], after


def test_a_replay_that_does_not_reproduce_the_rollout_is_refused(relabelled, monkeypatch, tmp_path, capsys):
    import shutil

    import training.eval.relabel as rl

    ws, src, _ = relabelled
    other = tmp_path / "ws"
    (other / "episodes" / "x").mkdir(parents=True)
    copy = other / "episodes" / "x" / src.name
    shutil.copy(src, copy)
    real = rl.rollout_env
    monkeypatch.setattr(rl, "rollout_env", lambda info, w, h: real(replace(info, seed=int(info.seed) + 1), w, h))
    [res] = rl.relabel([str(copy)], other, index=False)
    assert res.path is None and "replayed keypoints differ" in res.refused and "\n" not in res.line()
    from ghost_logs.cli.main import main

    assert main(["relabel", str(copy), "-w", str(other), "-q"]) == 1  # the command: one line per refusal
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and out[0].startswith(f"refused {copy}: replayed keypoints differ")
    assert not (other / "episodes" / "relabelled").exists()
    with pytest.raises(TrainingError, match="no such episode"):
        rl.relabel([str(tmp_path / "missing.mcap")], other)
    demo = EpisodeInfo(kind="teleop", source="sim", embodiment="aloha-right", task=TASK, seed=1)
    assert "only sim rollouts" in rl._refusal(demo, np.zeros((3, 10)))
    assert "lacks an executed /action" in rl._refusal(replace(demo, kind="rollout"), np.full((3, 10), np.nan))


def test_a_relabelled_split_trains_pi_lo_on_the_labels(relabelled):
    import json

    from ghost_logs.catalog.splits import create_split
    from ghost_logs.workspace import Workspace
    from training.data import LoDataConfig, LoDataset, split_episodes
    from training.preprocess import PreprocessConfig

    ws, _, res = relabelled
    create_split(ws, "dagger", "relabelled_from IS NOT NULL", val_frac=0.0, seed=0)
    _, eps = split_episodes(ws, "dagger")
    with EpisodeReader(res.path) as r:
        labels, instruction = r.actions("/action/expert"), r.instruction
    cache = Workspace(ws).cache_dir / "instructions-minilm.json"  # the labels are under test, not the encoder
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps({instruction: [0.0] * 384}))
    pre = PreprocessConfig(cameras=("left",), image_hw=(36, 48), patch_px=0, depth_cameras=())
    ds = LoDataset(eps, pre, ws, LoDataConfig(images=()), progress=False)
    item = ds[int(np.flatnonzero(ds.samples[:, 1] == 0)[0])]
    n = min(16, len(labels))
    np.testing.assert_allclose(item["action"][:n], labels[:n], atol=1e-6)
    assert len(eps[0].subgoal_steps) >= 1  # the true sub-goals, on the rollout's steps


def test_a_relabelled_split_trains_pi_hi_on_the_true_subgoals(relabelled):
    """DAgger for π_hi: at every step of a rollout that never reached its grasp, π_hi's target is the
    expert's grasp in the simulator (its demonstration of the same seed and layout, float64), not
    a sub-goal of the rollout's own trajectory."""
    import json

    from ghost_logs.catalog.splits import create_split
    from ghost_logs.workspace import Workspace
    from sim.episode import run_episode
    from training.data import HiDataConfig, HiDataset, split_episodes
    from training.eval.relabel import rollout_env
    from training.preprocess import PreprocessConfig

    ws, _, res = relabelled
    create_split(ws, "dagger-hi", "relabelled_from IS NOT NULL", val_frac=0.0, seed=0, overwrite=True)
    _, eps = split_episodes(ws, "dagger-hi")
    with EpisodeReader(res.path) as r:
        info, kp, instruction = r.record.info, r.trajectory()["keypoints"], r.instruction
    cache = Workspace(ws).cache_dir / "instructions-minilm.json"
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps({instruction: [0.0] * 384}))
    env = rollout_env(info, 48, 36)
    expert = run_episode(TASK, int(info.seed), "robot", env.cfg, variant=env.variant)
    grasp = np.asarray(expert.subgoals[0].keypoints, dtype=np.float64)  # (4, 3) m
    pre = PreprocessConfig(cameras=("left",), image_hw=(36, 48), patch_px=12, depth_cameras=("left",))
    ds = HiDataset(eps, pre, ws, HiDataConfig(), progress=False)
    assert len(ds) == len(kp) - 1  # every step before the last, where the unreached grasp is placed
    for i in (0, len(ds) // 2, len(ds) - 1):
        target = ds[i]["target"].astype(np.float64)
        np.testing.assert_allclose(target, grasp, atol=1e-5)
        assert np.linalg.norm(target - kp[-1], axis=1).min() > 0.02  # not where the noop rollout ended


def test_the_experts_subgoal_follows_the_target_state_a_push_a_hold_and_a_place():
    """``expert_subgoals`` on a scripted sequence of target states: the grasp follows a pushed
    target by its translation (the expert aims in the world frame), a close on air aims the
    grasp again, a held target heads for the place, a placed one for the withdrawal, one that stays
    tipped ends the labels; the next event after each step is the label of that step."""
    from ghost_logs.log.records import SubGoal
    from sim.oracle import TargetState
    from training.eval.relabel import expert_subgoals

    rng = np.random.default_rng(3)
    G, P, F = (rng.normal(size=(4, 3)) * 0.05 + c for c in ([0.1, 0.5, 0.1], [0.3, 0.6, 0.2], [0.0, 0.3, 0.4]))
    demo = [SubGoal(0, 30, "grasp", G), SubGoal(1, 60, "release", P), SubGoal(2, 80, "final", F)]
    p0 = np.array([0.12, 0.52, 0.03])
    pushed = p0 + np.array([0.05, 0.0, 0.0])
    st = lambda held, placed, pos, up=True: TargetState(held, held, placed, up, pos)  # noqa: E731
    states = ([st(False, False, p0)] * 3 + [st(False, False, pushed)] * 2   # standing, then pushed
              + [st(True, False, pushed)] * 3 + [st(False, False, pushed)]  # held, then dropped where it was
              + [st(True, False, pushed)] * 2 + [st(False, True, pushed)] * 2)  # held again, placed
    events = expert_subgoals(demo, states)
    G_pushed = G + (pushed - p0)  # float64, by hand: the same grasp, shifted by the push
    want = [G] * 3 + [G_pushed] * 2 + [P] * 3 + [G_pushed] + [P] * 2 + [F] * 1  # the label of steps 0 .. n-2
    steps = np.array([e.step for e in events])
    assert list(steps) == sorted(steps) and steps[-1] == len(states) - 1
    for t, w in enumerate(want):
        nxt = events[int(np.searchsorted(steps, t, side="right"))]  # as training.data reads them
        np.testing.assert_allclose(nxt.keypoints, w, atol=1e-9, err_msg=f"step {t}")
    assert [e.label for e in events] == ["grasp", "grasp", "release", "grasp", "release", "final"]
    tipped = [st(False, False, p0)] * 2 + [st(False, False, p0, up=False)] * 4
    assert [e.step for e in expert_subgoals(demo, tipped)] == [2]  # it stayed down: no label from the fall on
    wobble = [st(False, False, p0)] * 2 + [st(False, False, p0, up=False)] * 2 + [st(False, False, p0)] * 2
    ev = expert_subgoals(demo, wobble)  # tipped for two steps, then upright again: grasp throughout
    assert [(e.label, e.step) for e in ev] == [("grasp", 5)]
    assert expert_subgoals(demo[:1], states) == []  # no place to head for: no labels at all
    # a held plate's contacts flicker: closed and lifted, it is still in hand; let go over its
    # receptacle it is settling (the place check passes only once it rests): the withdrawal
    flicker = TargetState(True, False, False, True, pushed + [0, 0, 0.05], lift_m=0.05)
    settling = TargetState(False, False, False, True, pushed, over_receptacle=True)
    ev = expert_subgoals(demo, [st(False, False, p0), flicker, flicker, settling, settling])
    assert [e.label for e in ev] == ["grasp", "release", "final"] and [e.step for e in ev] == [1, 3, 4]
    # resting on a raised toy table it is 7 cm above its start: a closed gripper there holds nothing
    on_table = TargetState(True, False, True, True, pushed + [0, 0, 0.07], lift_m=0.07, over_receptacle=True)
    assert not on_table.held and expert_subgoals(demo, [st(False, False, p0), on_table, on_table])[-1].label == "final"


def test_an_expert_rollout_relabels_to_its_own_demonstrations_subgoals(tmp_path):
    """Relabelled, a rollout of the expert itself gets the sub-goals of its demonstration: grasp,
    place, withdrawal, each within a few steps of the demo's gripper event (read from the file)."""
    from tests.eval.conftest import SMALL
    from training.eval.config import EvalSpec
    from training.eval.evaluate import evaluate
    from training.eval.relabel import relabel

    s = evaluate(EvalSpec("expert", rollout=SMALL), [TASK], 1, 11, tmp_path, progress=False)
    src = Path(s.results[0].path)
    [res] = relabel([str(src)], tmp_path)
    assert not res.refused, res.refused
    with EpisodeReader(src) as r:
        assert r.record.outcome.success
        demo = {sg.label: sg.step for sg in r.subgoals()}  # the runner derives none; the index does
    with EpisodeReader(res.path) as r:
        got = sorted(r.subgoals(), key=lambda sg: sg.step)
        kp = r.trajectory()["keypoints"]
    assert [sg.label for sg in got] == ["grasp", "release", "final"]
    closed = np.flatnonzero(np.diff(np.asarray(_gripper(src), dtype=int)) == 1)  # open -> closed
    assert len(closed) >= 1 and abs(got[0].step - (closed[0] + 1)) <= 4, (got[0].step, closed[:3], demo)
    # the grasp label is where the gripper stood when it closed (same seed, same layout), within 1 cm
    assert np.linalg.norm(got[0].keypoints[3] - kp[closed[0] + 1][3]) < 0.01


def _gripper(path: Path) -> np.ndarray:
    with EpisodeReader(path) as r:
        return r.trajectory()["gripper_closed"]
