"""The closed-loop expert and recovery demonstrations, against the simulator's own checks: the
expert finishes from states a failing policy left (or says it cannot), a deliberate miss shows
grasp -> release -> grasp with its steps flagged, DART noise has the stated spread around the
logged clean action, and a clean start follows the open-loop plan step for step."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest

from bench.expert_recovery import run_case
from ghost_logs.cli.main import main as ghost
from ghost_logs.errors import SimError
from ghost_logs.log import messages as m
from ghost_logs.log.check import check_file
from ghost_logs.log.reader import EpisodeReader
from ghost_logs.subgoals import extract_subgoals
from sim.config import EpisodeConfig, RecoveryConfig
from sim.env import SimEnv
from sim.episode import run_episode
from sim.expert import Planner
from sim.human import HumanConfig, HumanPlanner
from sim.info import data_settings
from sim.model import SceneConfig
from sim.record import RecordJob

PHYSICS = EpisodeConfig(scene=SceneConfig(render=False))


def _finish(env: SimEnv, obs, max_steps: int = 400):  # noqa: ANN001, ANN202
    ex = env.expert()
    for _ in range(max_steps):
        a = ex.act(obs)
        if ex.done or env.done:
            break
        obs = env.step(a)
    return ex


@pytest.mark.parametrize("task, embodiment, seed", [("plate-on-table", "robot", 2), ("plate-in-bin", "human", 0)])
def test_the_expert_finishes_from_a_failing_policys_state(task: str, embodiment: str, seed: int) -> None:
    """Seed % 3 picks the perturbing policy of bench.expert_recovery (0 offset, 1 drop, 2 random)."""
    c = run_case(task, embodiment, seed)
    if c.recoverable:
        assert c.success and not c.reported, c
    else:
        assert c.reported and not c.success, c


@pytest.mark.parametrize("drop", [False, True])
def test_handed_over_in_hand_or_after_a_drop_it_places(drop: bool) -> None:
    with SimEnv("mug-in-bin", 3, "robot", PHYSICS) as env:
        obs = env.reset()
        ex = env.expert()
        while ex.planner.phase != "carry":
            a = ex.act(obs)
            obs = env.step(a)
        for _ in range(6 if drop else 0):  # the policy opens the gripper over the table
            a[9] = 0.06
            obs = env.step(a)
        target = env.layout.target
        assert all(env.scene.finger_contacts(target)) != drop
        ex = _finish(env, obs)
        assert all(o.success for o in env.step_status()), env.step_status()
        assert not ex.failure
        closes = [e for _, e in ex.events if e == "close"]
        assert len(closes) == (1 if drop else 0)  # re-grasped only what it had dropped


def test_a_tipped_mug_is_reported_and_the_expert_holds_still() -> None:
    with SimEnv("mug-in-bin", 3, "robot", PHYSICS) as env:
        obs = env.reset()
        sc = env.scene
        adr = sc.model.jnt_qposadr[sc.model.body_jntadr[sc.prop_body[env.layout.target]]]
        q = sc.data.qpos[adr + 3: adr + 7].copy()
        side = np.zeros(4)
        mujoco.mju_mulQuat(side, np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0]), q)  # 90 deg about x
        sc.data.qpos[adr + 2] += 0.05
        sc.data.qpos[adr + 3: adr + 7] = side
        for _ in range(30):  # falls and comes to rest on its side
            obs = env.step(obs.proprio)
        assert sc.prop_rot(env.layout.target)[2, 2] < 0.5
        ex = env.expert()
        a0 = ex.act(obs)
        assert ex.done and "tipped over" in ex.failure
        np.testing.assert_array_equal(ex.act(obs), a0)
        # holding still is holding where the gripper is (the sim's forward kinematics)
        np.testing.assert_allclose(a0[:3], env.scene.ee_pose()[:3, 3], atol=0.01)


@pytest.mark.parametrize("embodiment, task, seed", [("robot", "mug-in-bin", 3), ("human", "mug-on-table", 4)])
def test_a_clean_start_streams_the_open_loop_plan(embodiment: str, task: str, seed: int) -> None:
    """The plan of Planner.run, from the same stream, executed open loop: the same actions."""
    cfg = replace(PHYSICS, human=HumanConfig(miss_prob=0.0))
    closed, planned = [], []
    with SimEnv(task, seed, embodiment, cfg) as env:
        obs = env.reset()
        ex = env.expert()
        while True:
            a = ex.act(obs)
            if ex.done:
                break
            closed.append(a)
            obs = env.step(a)
        assert all(o.success for o in env.step_status())
    with SimEnv(task, seed, embodiment, cfg) as env:
        env.reset()
        rng = env.rng("demonstrator")
        p = HumanPlanner(env.scene, rng, cfg.expert, cfg.human) if env.human else Planner(env.scene, rng, cfg.expert)
        for cmd in p.run(*env.start_pose):
            planned.append(env.command_action(cmd))
            env.step(planned[-1])
    np.testing.assert_array_equal(np.array(closed), np.array(planned))


def test_a_deliberate_miss_reads_grasp_release_grasp(tmp_path: Path) -> None:
    cfg = replace(PHYSICS, recovery=RecoveryConfig(miss_prob=1.0))
    r = run_episode("mug-in-bin", 3, "robot", cfg, tmp_path / "miss.mcap")
    assert r.outcome.success
    assert check_file(tmp_path / "miss.mcap") == []
    with EpisodeReader(tmp_path / "miss.mcap") as rd:
        traj = rd.trajectory()
        flags = {int(np.searchsorted(rd.step_times_ns, t)): msg.data for _, t, msg in rd.messages([m.TOPIC_RECOVERY])}
        extra = rd.record.info.extra
        logged = rd.subgoals()
        topics = set(rd.topics)
    # sub-goals recomputed from the logged gripper command and keypoints
    sg = extract_subgoals(traj["action"][:, 9], traj["keypoints"])
    assert [s.label for s in sg[:3]] == ["grasp", "release", "grasp"]
    assert [s.label for s in logged[:3]] == ["grasp", "release", "grasp"]
    first_close, first_open, second_close, place_open = (s.step for s in sg[:4])
    # the first close held nothing: the fingers closed on air; the second on the mug (the
    # simulator's finger gap just before each release)
    gap = traj["gripper_opening_m"]
    assert gap[first_open - 1] < 0.005 and gap[place_open - 1] > 0.03
    assert flags[first_close] == "miss" and flags[second_close] == "regrasp"
    assert all(flags.get(k) for k in range(first_close, second_close + 1))  # flagged throughout
    assert extra["recovery"] == "miss" and extra["miss_prob"] == "1.0"
    assert m.TOPIC_ACTION_EXPERT not in topics  # no DART: no second action stream


def test_dart_noise_has_its_spread_around_the_logged_expert_action(tmp_path: Path) -> None:
    sigma = 0.003
    cfg = replace(PHYSICS, recovery=RecoveryConfig(dart_noise_m=sigma))
    r = run_episode("mug-in-bin", 3, "robot", cfg, tmp_path / "dart.mcap")
    assert r.outcome.success
    with EpisodeReader(tmp_path / "dart.mcap") as rd:
        executed = rd.trajectory()["action"]
        clean = np.array([np.r_[msg.position_m, msg.rotation_6d, msg.gripper_opening_m]
                          for _, _, msg in rd.messages([m.TOPIC_ACTION_EXPERT])], dtype=np.float64)
        assert rd.record.info.extra["dart_noise_m"] == "0.003"
    assert clean.shape == executed.shape
    d = executed[:, :3] - clean[:, :3]
    n = d.size
    assert abs(d.std() / sigma - 1) < 5 / np.sqrt(2 * n)  # the sample std's own spread, 5 sigma
    assert abs(d.mean()) < 5 * sigma / np.sqrt(n)
    np.testing.assert_array_equal(executed[:, 9], clean[:, 9])
    # rotation: the angle between the two frames (columns of the 6D rotation, orthonormalised here)
    def frames(r6: np.ndarray) -> np.ndarray:
        a = r6[:, 0:3] / np.linalg.norm(r6[:, 0:3], axis=1, keepdims=True)
        b = r6[:, 3:6] - (r6[:, 3:6] * a).sum(1, keepdims=True) * a
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        return np.stack([a, b, np.cross(a, b)], axis=2)
    Ra, Rb = frames(executed[:, 3:9]), frames(clean[:, 3:9])
    angle = np.arccos(np.clip((np.einsum("nij,nij->n", Ra, Rb) - 1) / 2, -1, 1))
    expected = sigma / cfg.recovery.dart_lever_m * np.sqrt(8 / np.pi)  # mean norm of a 3-D Gaussian
    assert abs(angle.mean() / expected - 1) < 0.2


@pytest.mark.parametrize("kw, what", [({"miss_prob": -0.1}, "miss probability"), ({"miss_prob": 1.5}, "miss probability"),
                                      ({"dart_noise_m": -0.01}, "DART noise")])
def test_bad_recovery_options_are_refused_before_any_work(tmp_path: Path, kw: dict, what: str) -> None:
    with pytest.raises(SimError, match=what):
        RecordJob("mug-in-bin", "robot", 1, 0, tmp_path, **kw)
    with pytest.raises(SimError, match="robot episodes"):
        RecordJob("mug-in-bin", "human", 1, 0, tmp_path, dart_noise_m=0.003)
    assert not (tmp_path / "episodes").exists()


def test_the_cli_says_what_is_wrong_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    rc = ghost(["sim", "record", "--task", "mug-in-bin", "--workspace", str(tmp_path), "--miss-prob", "2"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "miss probability" in err
    assert not (tmp_path / "episodes").exists()


def test_default_settings_leave_the_episode_id_as_it_was() -> None:
    assert "recovery" not in data_settings("robot", EpisodeConfig(), None)
    assert data_settings("robot", replace(EpisodeConfig(), recovery=RecoveryConfig(miss_prob=0.2)), None)["recovery"]


def test_the_writer_keeps_the_recovery_flag_and_a_label_on_a_step_without_an_executed_action(tmp_path: Path) -> None:
    # a rollout's last observation has no executed action, yet relabelling gives it the expert's
    from ghost_logs.log.writer import EpisodeWriter

    with SimEnv("mug-in-bin", 0, "robot", PHYSICS) as env:
        obs = env.reset()
        w = EpisodeWriter(tmp_path / "e.mcap", env.info, start_time_ns=env.start_time_ns).open()
        w.write_step(keypoints=obs.keypoints, gripper_opening_m=0.05, action=np.ones(10), expert_action=np.zeros(10),
                     recovery="regrasp")
        w.write_step(keypoints=obs.keypoints, gripper_opening_m=0.05, expert_action=np.full(10, 2.0))
        w.finish()
    with EpisodeReader(tmp_path / "e.mcap") as rd:
        assert rd.num_steps == 2
        (_, _, msg), = rd.messages([m.TOPIC_RECOVERY])
        assert msg.data == "regrasp"
        labels = [msg for _, _, msg in rd.messages([m.TOPIC_ACTION_EXPERT])]
        assert len(labels) == 2 and labels[1].gripper_opening_m == 2.0
    assert check_file(tmp_path / "e.mcap") == []
