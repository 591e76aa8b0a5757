"""The playback window: consecutive windows join for a page on the server's clock and for a slower
one, and the frames the page gets decode back to the composed images."""

from __future__ import annotations

import base64
import itertools
import json
import re

import cv2
import numpy as np
import pytest

from dashboards import player


@pytest.mark.parametrize("fps", [10.0, 15.0, 30.0])
@pytest.mark.parametrize("num_steps", [5, 11, 200])
@pytest.mark.parametrize("page_speed", [1.0, 0.5])  # < 1: a loaded page that swaps frames late
def test_consecutive_windows_join_without_a_gap(fps, num_steps, page_speed):
    """On the server's clock the page never skips or repeats a step; a page slower than that keeps
    real time as a video player does, by skipping forward, never back."""
    start, shown, skips = 3 % num_steps, [], 0
    w = player.plan(start, num_steps, fps, first=True)
    i = w.start_index
    for _ in range(6):
        # what the page shows before the next window arrives: one step per 1/fps at its own speed,
        # holding the window's last step
        n_shown = min(int(w.send_next_after_s * fps * page_speed) + 1, len(w.steps) - i)
        shown += w.steps[i:i + n_shown]
        nxt = player.plan(w.next_start, num_steps, fps)
        want = (shown[-1] + 1) % num_steps
        if want in nxt.steps:  # what the page's script does
            i = nxt.steps.index(want)
        else:
            i, skips = nxt.start_index, skips + 1
        w = nxt
    gaps = [(b - a) % num_steps for a, b in itertools.pairwise(shown)]
    if page_speed == 1.0:  # on the server's clock: every step follows the one before, around the end
        assert gaps == [1] * len(gaps), shown
    else:
        assert skips > 0 or num_steps <= 11  # it did fall behind (short episodes wrap inside one window)
        assert all(1 <= g < num_steps // 2 + 1 for g in gaps), shown  # forward only


def _payload(page_html: str) -> dict:
    return json.loads(re.search(r"const data = (\{.*?\});\n", page_html, re.S).group(1))


def test_the_page_gets_the_composed_frames():
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.integers(0, 255, (240, 320, 3), dtype=np.uint8), (9, 9), 0)
    w = player.plan(0, 4, 15.0, first=True)
    frames = [[("left (colour)", np.roll(base, k, axis=1)), ("wrist (colour)", base[::-1].copy())] for k in w.steps]
    data = _payload(player.html(frames, w, [k / 15 for k in w.steps], 15.0, 4))
    assert data["steps"] == w.steps and len(data["frames"]) == len(w.steps)
    for urls, row in zip(data["frames"], frames, strict=True):
        for url, (_, rgb) in zip(urls, row, strict=True):
            head, b64 = url.split(",", 1)
            assert head == "data:image/jpeg;base64"
            got = cv2.imdecode(np.frombuffer(base64.b64decode(b64), np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
            mse = np.mean((got.astype(np.float64) - rgb.astype(np.float64)) ** 2)
            assert 10 * np.log10(255.0 ** 2 / mse) > 30.0  # the same picture, RGB order kept, JPEG-close


def test_text_from_the_episode_cannot_end_the_script():
    w = player.plan(0, 2, 15.0, first=True)
    evil = "</script><script>alert(1)</script><b>"
    rgb = np.zeros((8, 8, 3), np.uint8)
    page_html = player.html([[(evil, rgb)]] * len(w.steps), w, [0.0] * len(w.steps), 15.0, 2, title=evil)
    assert page_html.count("<script>") == 1 and page_html.count("</script>") == 1
    assert "<b>" not in page_html
    assert _payload(page_html)["title"] == evil  # shown as text (textContent), not parsed


def test_rows_of_different_images_are_refused():
    w = player.plan(0, 2, 15.0, first=True)
    rgb = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match="same images"):
        player.html([[("a", rgb)], [("a", rgb), ("b", rgb)]], w, [0.0, 0.1], 15.0, 2)


def test_a_pause_lands_in_the_window_of_the_episode_shown():
    """Pause after playing: the step the page's timer had reached in the last window sent. Switching
    episode while playing drops the old episode's window, so neither the new episode's next window
    nor its pause lands on a step of the old one."""
    fps, state = 15.0, {}
    a = player.plan(40, 120, fps)  # a window of episode A, sent at t = 100 s
    player.sent(state, "A", a, 100.0, fps)
    # paused 0.5 s later: the timer had shown 7 steps after the window's start (1 step per 1/15 s)
    assert player.resume_step(dict(state), "A", False, 120, 100.5) == a.steps[a.start_index + 7]
    player.due(state, "A", a)
    assert player.resume_step(dict(state), "A", True, 120, 101.0) == a.next_start  # the next window of A
    # switched to B (60 steps) while A played: nothing of A's carries over
    assert player.is_first(state, "B")
    assert player.resume_step(state, "B", True, 60, 101.0) is None and not state
    b = player.plan(0, 60, fps, first=True)
    player.sent(state, "B", b, 102.0, fps)
    assert player.resume_step(state, "B", False, 60, 102.2) == b.steps[b.start_index + 3]
    player.sent(state, "A", a, 100.0, fps)  # a stale window of A, then paused on B: B's slider stays
    assert player.resume_step(state, "B", False, 60, 100.5) is None and not state
