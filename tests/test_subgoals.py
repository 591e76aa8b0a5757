from __future__ import annotations

import numpy as np
import pytest

from ghost_logs.errors import GhostError
from ghost_logs.subgoals import extract_subgoals, gripper_transitions, subgoals_from_events


def _kp(T: int) -> np.ndarray:
    # keypoints that encode their own step, so we can see which frame a sub-goal took
    return np.arange(T, dtype=float)[:, None, None] * np.ones((T, 4, 3))


def test_close_open_final_at_the_transition_frames() -> None:
    g = np.r_[np.full(10, 0.05), np.zeros(20), np.full(8, 0.05)]
    sg = extract_subgoals(g, _kp(len(g)))
    assert [(s.step, s.label) for s in sg] == [(10, "grasp"), (30, "release"), (37, "final")]
    assert [s.index for s in sg] == [0, 1, 2]
    assert all(s.source == "gripper" for s in sg)
    np.testing.assert_array_equal(sg[1].keypoints, np.full((4, 3), 30.0))


def test_hysteresis_ignores_chatter_between_thresholds_and_short_twitches() -> None:
    g = np.full(40, 0.05)
    g[5:8] = 0.012          # between the thresholds: neither closed nor open
    g[12] = 0.0             # a one-step twitch, shorter than min_hold_steps
    g[20:30] = 0.0          # a real close...
    g[24] = 0.013           # ...with noise that stays below open_above
    sg = extract_subgoals(g, _kp(40), close_below_m=0.01, open_above_m=0.015, min_hold_steps=2)
    assert [(s.step, s.label) for s in sg] == [(20, "grasp"), (30, "release"), (39, "final")]


def test_min_hold_one_counts_every_crossing() -> None:
    g = np.full(10, 0.05)
    g[3] = 0.0
    assert gripper_transitions(g, min_hold_steps=1) == [(3, "close"), (4, "open")]


def test_starting_closed_and_transition_on_last_frame() -> None:
    g = np.r_[np.zeros(5), np.full(5, 0.05), np.zeros(1)]
    sg = extract_subgoals(g, _kp(len(g)), min_hold_steps=2)
    # the last-frame close holds "until the end", and there is no duplicate final sub-goal
    assert [(s.step, s.label) for s in sg] == [(5, "release"), (10, "grasp")]


def test_no_transitions_gives_only_the_final_frame() -> None:
    sg = extract_subgoals(np.full(7, 0.05), _kp(7))
    assert [(s.step, s.label) for s in sg] == [(6, "final")]
    assert extract_subgoals(np.zeros(0), np.zeros((0, 4, 3))) == []


@pytest.mark.parametrize(
    "g, kp, kwargs, match",
    [
        (np.zeros(5), np.zeros((4, 4, 3)), {}, "5 steps"),
        (np.zeros(5), np.zeros((5, 3, 3)), {}, r"\(T, 4, 3\)"),
        (np.zeros(5), np.zeros((5, 4, 3)), {"close_below_m": 0.02, "open_above_m": 0.01}, "close_below_m < open_above_m"),
        (np.zeros(5), np.zeros((5, 4, 3)), {"min_hold_steps": 0}, "min_hold_steps"),
        (np.array([0.0, np.nan]), np.zeros((2, 4, 3)), {}, "NaN"),
    ],
)
def test_bad_input_is_refused(g: np.ndarray, kp: np.ndarray, kwargs: dict, match: str) -> None:
    with pytest.raises(GhostError, match=match):
        extract_subgoals(g, kp, **kwargs)


def test_subgoals_from_events_labels_and_final() -> None:
    sg = subgoals_from_events([(3, "close"), (7, "open")], _kp(12), source="annotation")
    assert [(s.index, s.step, s.label) for s in sg] == [(0, 3, "grasp"), (1, 7, "release"), (2, 11, "final")]
    assert all(s.source == "annotation" for s in sg)
    np.testing.assert_array_equal(sg[1].keypoints, np.full((4, 3), 7.0))
    # an event on the last frame is the last sub-goal: no duplicate "final"
    assert [(s.step, s.label) for s in subgoals_from_events([(2, "close"), (5, "open")], _kp(6), "gripper")] == [
        (2, "grasp"), (5, "release")]
    assert [(s.step, s.label) for s in subgoals_from_events([], _kp(4), "annotation")] == [(3, "final")]
    assert subgoals_from_events([], np.zeros((0, 4, 3)), "gripper") == []


def test_extract_subgoals_is_subgoals_from_events_of_the_transitions() -> None:
    g = np.r_[np.full(6, 0.05), np.zeros(9), np.full(5, 0.05)]
    kp = _kp(len(g))
    a, b = extract_subgoals(g, kp), subgoals_from_events(gripper_transitions(g), kp, "gripper")
    assert [(s.index, s.step, s.label, s.source) for s in a] == [(s.index, s.step, s.label, s.source) for s in b]
    assert [(s.step, s.label) for s in a] == [(6, "grasp"), (15, "release"), (19, "final")]


@pytest.mark.parametrize(
    "events, kp, match",
    [
        ([(2, "squeeze")], _kp(5), "squeeze"),
        ([(5, "close")], _kp(5), "outside"),
        ([(-1, "open")], _kp(5), "outside"),
        ([], np.zeros((5, 3, 3)), r"\(T, 4, 3\)"),
    ],
)
def test_subgoals_from_events_refuses_bad_input(events: list, kp: np.ndarray, match: str) -> None:
    with pytest.raises(GhostError, match=match):
        subgoals_from_events(events, kp, "gripper")
