"""Real-time playback: the server composes a window of steps (every camera, overlays included), the
page swaps them on a timer at the recording's rate.

A Streamlit rerun per step costs a round trip, the script and the image uploads — a few steps per
second on a loaded machine, far from a 15 Hz recording. So playback sends ~2 s of steps at once as
JPEG data URLs and a small script shows one per ``1/fps``. The next window is composed in the
background while the page plays this one and is sent a little early; the page continues from the
step it last showed, so consecutive windows join without a jump or a repeat.

The script is this module's constant with the frames as JSON data, never user text.
"""

from __future__ import annotations

import base64
import json
import time
from collections.abc import Mapping, MutableMapping
from dataclasses import dataclass
from typing import Any

import numpy as np

WINDOW_S = 2.0        # seconds of steps per window: long enough to hide a rerun
FIRST_WINDOW_S = 0.6  # the first window after *play* is short, so the first frames come at once
OVERLAP_S = 0.4       # the next window is sent this early, so the page never waits on the server
LOOKBACK_S = 0.6      # and starts this far back, for a page that plays slower than the server's clock

SCRIPT = """<div class="ghost-player" id="__ID__">
<p data-testid="ghost-player-step" style="font-size:0.875rem;opacity:0.7;margin:0 0 4px 0"></p>
<div style="display:flex;gap:8px;flex-wrap:wrap">__FIGURES__</div>
</div>
<script>
(() => {
  const data = __DATA__;
  const root = document.getElementById(data.id);
  if (!root) return;
  const imgs = root.querySelectorAll('img'), label = root.querySelector('[data-testid="ghost-player-step"]');
  if (window.__ghostPlayer) clearInterval(window.__ghostPlayer);
  // continue after the step the previous window showed last (windows overlap); else at the start
  let i = data.steps.indexOf(((window.__ghostPlayerLast ?? -2) + 1) % data.num_steps);
  if (i < 0) i = data.start;
  const show = () => {
    imgs.forEach((im, c) => { im.src = data.frames[i][c]; });
    label.textContent = `${data.title}step ${data.steps[i]} · t = ${data.times[i].toFixed(2)} s · playing`;
    window.__ghostPlayerLast = data.steps[i];
  };
  show();
  const timer = setInterval(() => {  // stops at the window's end, or when the page drops the player
    if (root.isConnected && i + 1 < data.steps.length) { i += 1; show(); } else clearInterval(timer);
  }, 1000 / data.fps);
  window.__ghostPlayer = timer;
})();
</script>"""


@dataclass(frozen=True)
class Window:
    """The steps one window holds (``steps[start_index]`` is where the server's clock is), and when
    the server sends the next one."""

    steps: list[int]
    start_index: int
    next_start: int
    send_next_after_s: float


def plan(start: int, num_steps: int, fps: float, first: bool = False) -> Window:
    """Steps from ``start`` (wrapping at the episode's end) for :data:`WINDOW_S`
    (:data:`FIRST_WINDOW_S` when ``first``), preceded by :data:`LOOKBACK_S` of steps unless ``first``;
    the next window starts :data:`OVERLAP_S` before this one ends."""
    n = max(1, min(num_steps, round((FIRST_WINDOW_S if first else WINDOW_S) * fps)))
    overlap = min(n - 1, round(OVERLAP_S * fps))
    back = 0 if first else min(round(LOOKBACK_S * fps), max(num_steps - n, 0))
    steps = [(start + i) % num_steps for i in range(-back, n)]
    return Window(steps, back, (start + n - overlap) % num_steps, (n - overlap) / fps)


# Session keys of playback: where the next window starts, and what the page was sent last (to
# pause at the step it showed). Each holds its episode's id: a window of another episode is stale.
NEXT_KEY, SENT_KEY = "_play_next", "_play_at"


def sent(state: MutableMapping[str, Any], episode_id: str, window: Window, sent_s: float, fps: float) -> None:
    """Note the window just sent to the page at monotonic time ``sent_s`` (a pause lands in it)."""
    state[SENT_KEY] = (episode_id, window.steps[window.start_index:], sent_s, fps)


def due(state: MutableMapping[str, Any], episode_id: str, window: Window) -> None:
    """The next window is due: it starts where ``window`` said."""
    state[NEXT_KEY] = (episode_id, window.next_start)


def resume_step(state: MutableMapping[str, Any], episode_id: str, playing: bool, num_steps: int,
                now_s: float) -> int | None:
    """The step the view continues at: playing, where the next window starts; paused after playing,
    the step the page was showing at ``now_s`` (its timer's position in the last window sent);
    else None (the slider's own). Playback state of another episode (switched while playing) is
    dropped, never applied to this one."""
    for key in (NEXT_KEY, SENT_KEY):
        if key in state and state[key][0] != episode_id:
            del state[key]
    if playing:
        nxt = state.pop(NEXT_KEY, None)
        return None if nxt is None else nxt[1] % num_steps
    state.pop(NEXT_KEY, None)
    sent = state.pop(SENT_KEY, None)
    if sent is None:
        return None
    _, steps, sent_s, fps = sent
    return steps[min(max(int((now_s - sent_s) * fps), 0), len(steps) - 1)] % num_steps


def is_first(state: Mapping[str, Any], episode_id: str) -> bool:
    """Whether the next window is the first of a playback of ``episode_id`` (nothing sent yet)."""
    return state.get(SENT_KEY, ("",))[0] != episode_id


def jpeg_data_url(rgb: np.ndarray, quality: int = 85) -> str:
    """``rgb`` (H, W, 3) uint8 as a ``data:image/jpeg;base64,...`` URL."""
    import cv2

    # cvtColor, not rgb[..., ::-1]: numpy's copy of the reversed view costs more than the encode
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:  # cv2 fails only on an empty or malformed array, which the composer never makes
        raise ValueError("JPEG encoding failed")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def html(frames: list[list[tuple[str, np.ndarray]]], window: Window, times_s: list[float], fps: float,
         num_steps: int, title: str = "") -> str:
    """The player for one window. ``frames[i]``: (caption, rgb (H, W, 3) uint8) per image at
    ``window.steps[i]``; every step has the same images in the same order."""
    if not frames or any(len(f) != len(frames[0]) for f in frames):
        raise ValueError("every step of a window needs the same images")
    pid = f"ghost-player-{time.monotonic_ns()}"
    data = {"id": pid, "fps": float(fps), "num_steps": int(num_steps), "steps": [int(s) for s in window.steps],
            "start": window.start_index,
            "times": [float(t) for t in times_s], "title": title,
            "frames": [[jpeg_data_url(rgb) for _, rgb in f] for f in frames]}
    figures = "".join(
        f'<figure style="margin:0;flex:1 1 0;min-width:160px"><img style="width:100%;image-rendering:auto" '
        f'alt="{_escape(cap)}"/><figcaption style="font-size:0.8rem;opacity:0.7">{_escape(cap)}</figcaption></figure>'
        for cap, _ in frames[0])
    # a ``<`` inside the script (``</script>``, ``<!--``) could end it early: JSON spells it \u003c
    payload = json.dumps(data).replace("<", "\\u003c")
    return SCRIPT.replace("__ID__", pid).replace("__FIGURES__", figures).replace("__DATA__", payload)


def _escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").replace('"', "&quot;")
