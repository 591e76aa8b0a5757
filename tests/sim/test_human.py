"""The simulated human: a pinch that holds only what lies between thumb and index, its own
behaviour, and sub-goals that agree with the simulator's own finger-object contacts."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ghost_logs.log.reader import EpisodeReader
from sim.config import EpisodeConfig, RecoveryConfig
from sim.env import SimEnv
from sim.episode import run_episode
from sim.geometry import top_down_rotation
from sim.hand import PINCH_TOLERANCE_M, hand_pose_for_grasp_centre
from sim.human import HumanConfig
from sim.model import SceneConfig
from sim.objects import PROPS

PHYSICS = EpisodeConfig(scene=SceneConfig(render=False))


def _pinch_at(env: SimEnv, point: np.ndarray, aperture: float = 0.07) -> None:
    R = top_down_rotation(0.3)
    env.scene.set_hand(hand_pose_for_grasp_centre(R, point, aperture), aperture)


@pytest.mark.parametrize("miss_m, held", [(0.0, True), (0.02, False), (0.20, False)])
def test_the_pinch_holds_only_what_is_between_thumb_and_index(miss_m: float, held: bool) -> None:
    with SimEnv("mug-in-bin", 1, "human", PHYSICS) as env:
        env.reset()
        sc, target = env.scene, env.layout.target
        mug = PROPS[target]
        start = sc.prop_pos(target)
        side = np.array([start[0] - 0.35, start[1], 0.0])  # away from every other prop
        side /= np.linalg.norm(side[:2])
        p = start + np.array([0, 0, mug.grasp_height_m]) + (mug.radius_m + miss_m) * side * (miss_m > 0)
        _pinch_at(env, p)
        assert (sc.close_hand() == target) == held
        for k in range(10):  # lift the hand 10 cm
            _pinch_at(env, p + [0, 0, 0.01 * (k + 1)], 0.0)
            sc.step_physics()
        lifted = sc.prop_pos(target)[2] - start[2]
        assert bool(lifted > 0.05) == held, lifted  # the simulator's state: the mug went up, or stayed
        if held:  # thumb and index rest on the mug's surface, not inside it or off it
            assert sc.hand_contacts(target) == (True, True)


def test_a_deliberately_missed_aim_fails_and_is_logged_failed(tmp_path: Path) -> None:
    cfg = replace(EpisodeConfig(scene=SceneConfig(width=32, height=32)), human=HumanConfig(aim_bias_m=0.2, miss_prob=0.0))
    r = run_episode("mug-on-table", 2, "human", cfg, tmp_path / "miss.mcap")
    assert not r.outcome.success and r.outcome.steps_completed == 0
    assert r.outcome.failure_reason.startswith("grasp: not held")
    # the closed-loop expert re-aimed until its bound, then said it cannot finish
    assert [e for _, e in r.events].count("close") == EpisodeConfig().recovery.max_grasp_attempts
    with EpisodeReader(tmp_path / "miss.mcap") as rd:
        assert rd.record.outcome.success is False and [o.success for o in rd.outcomes()] == [False, False]
        assert rd.record.info.extra["expert_failure"] == r.expert_failure and "grasps of the" in r.expert_failure


def _contacts(task: str, seed: int, embodiment: str) -> tuple[list[bool], list]:
    """Per logged step: both fingers touching the target (the simulator's contacts / distances)."""
    touching = []
    with SimEnv(task, seed, embodiment, PHYSICS) as env:
        obs = env.reset()
        ex = env.expert()
        while True:
            a = ex.act(obs)
            if ex.done:
                break
            sc = env.scene
            c = sc.finger_contacts(env.layout.target) if embodiment == "robot" else sc.hand_contacts(env.layout.target)
            touching.append(all(c))
            obs = env.step(a)
    return touching, run_episode(task, seed, embodiment, PHYSICS).subgoals


@pytest.mark.parametrize("embodiment, task, seed", [("robot", "mug-in-bin", 4), ("robot", "plate-on-table", 5),
                                                    ("human", "mug-on-table", 6), ("human", "plate-in-bin", 7)])
def test_subgoals_agree_with_the_simulators_contact_transitions(embodiment: str, task: str, seed: int) -> None:
    touching, subgoals = _contacts(task, seed, embodiment)
    t = np.array(touching)
    onset = int(np.argmax(t))
    end = int(len(t) - np.argmax(t[::-1]))  # first step after the last contact
    assert t.any() and t[onset:end].mean() > 0.9  # one contact phase: the grasp
    grasp, release = (s.step for s in subgoals if s.label in ("grasp", "release"))
    # the close command comes first; the fingers reach the object a few steps later
    assert 0 < onset - grasp <= (6 if embodiment == "robot" else 1), (grasp, onset)
    assert 0 < end - release <= (4 if embodiment == "robot" else 1), (release, end)


def test_the_human_behaves_differently_from_the_robot() -> None:
    tilt = {}
    for emb in ("robot", "human"):
        horiz, offsets = [], []
        for seed in range(8):
            r = run_episode("mug-in-bin", seed, emb, PHYSICS)
            close = r.events[0][0]
            d = r.true_keypoints[close, 3] - r.true_keypoints[close - 3, 3]
            horiz.append(np.linalg.norm(d[:2]) / np.linalg.norm(d))
            with SimEnv("mug-in-bin", seed, emb, PHYSICS) as env:  # where the target stood
                env.reset()
                c = env.scene.prop_pos(env.layout.target)
            offsets.append(np.linalg.norm(r.true_keypoints[close, 3, :2] - c[:2]))
        tilt[emb] = (np.array(horiz), np.array(offsets))
    robot_h, robot_off = tilt["robot"]
    human_h, human_off = tilt["human"]
    assert robot_h.max() < 0.1            # the teleoperator descends straight down ...
    assert np.median(human_h) > 0.15      # ... the person reaches in at a slant
    assert robot_off.max() < 0.006        # the robot pinches the mug across its axis ...
    assert human_off.max() > 0.015        # ... the person sometimes by the rim or the handle
    assert np.ptp(human_off) > 0.015


def test_default_noise_gives_a_success_rate_that_is_measured_not_built_in() -> None:
    """Tight aim: every grasp holds; the pinch tolerance is what makes wider scatter fail."""
    # one pinch each, no deliberate miss: the aim alone decides (a missed pinch is retried otherwise)
    one_shot = replace(PHYSICS, recovery=RecoveryConfig(max_grasp_attempts=1))
    tight = replace(one_shot, human=HumanConfig(aim_noise_m=0.0, miss_prob=0.0))
    loose = replace(one_shot, human=HumanConfig(aim_noise_m=3 * PINCH_TOLERANCE_M, miss_prob=0.0))
    seeds = range(6)
    ok_tight = [run_episode("mug-in-bin", s, "human", tight).outcome.success for s in seeds]
    ok_loose = [run_episode("mug-in-bin", s, "human", loose).outcome.success for s in seeds]
    assert all(ok_tight), ok_tight
    assert sum(ok_loose) < len(seeds), ok_loose
