"""The runner's goal tracker, given the target's state, follows what the closed-loop expert heads
for: through an expert episode that closes on air first (a deliberate miss), the current sub-goal
is the grasp while nothing is held — the close on air included — the place while the simulator's
contacts hold the target, the withdrawal once it is placed."""

from __future__ import annotations

import numpy as np

from sim.config import EpisodeConfig, RecoveryConfig
from sim.env import SimEnv
from sim.model import SceneConfig
from sim.oracle import target_state, true_subgoals
from training.live.policy import GoalTracker

TASK, SEED = "mug-in-bin", 5


def test_the_tracker_keeps_the_grasp_through_a_close_on_air_then_the_place_while_held():
    scene = SceneConfig(width=48, height=36, render=False)
    with SimEnv(TASK, SEED, cfg=EpisodeConfig(scene=scene), render=False) as clean:
        clean.reset()
        demo = true_subgoals(clean)  # the clean demonstration of the same scene
    labels = [sg.label for sg in demo]
    assert labels == ["grasp", "release", "final"], labels
    cfg = EpisodeConfig(scene=scene, recovery=RecoveryConfig(miss_prob=1.0))
    with SimEnv(TASK, SEED, cfg=cfg, render=False) as env:
        obs = env.reset()
        expert = env.expert()
        by_state = GoalTracker(demo, 0.03)
        rows = []  # (closed, held by contacts, current label, its keypoints)
        for _ in range(400):
            st = target_state(env)
            statuses = list(env.step_status())
            by_state.update(obs, statuses, st)
            rows.append((st.closed, st.contacts, by_state.current.label, by_state.current.keypoints))
            if expert.done:
                break
            obs = env.step(expert.act(obs))
        assert expert.done and not expert.failure, expert.failure
        assert all(s.success for s in env.step_status())
    closes = [k for k in range(1, len(rows)) if rows[k][0] and not rows[k - 1][0]]
    assert len(closes) >= 2  # the miss, then the grasp
    miss = closes[0]
    air = [r for r in rows[miss:closes[1]] if r[0] and not r[1]]  # closed, nothing between the fingers
    assert air and all(r[2] == "grasp" for r in air)
    # the target did not move before the real grasp: the grasp sub-goal is the demo's (within the
    # millimetres the miss's closing fingers may nudge it)
    np.testing.assert_allclose(air[0][3], np.asarray(demo[0].keypoints, dtype=np.float64), atol=2e-3)
    held = [r for r in rows[closes[1]:] if r[0] and r[1]]
    assert held and sum(r[2] == "release" for r in held) >= 0.9 * len(held)
    assert rows[-1][2] == "final"
