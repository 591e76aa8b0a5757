"""Real-time playback, as a video player does it: the page fetches composed frames over HTTP ahead
of the step it shows and swaps them on its own clock; the server only answers frame requests.

A Streamlit rerun per step costs a round trip, the script and the image uploads: a few steps per
second on a loaded machine, far from a 15 Hz recording. Sending seconds of frames at once inside
the page (an earlier design) made the browser stall ~0.6 s each time a multi-megabyte window
arrived. So *play* sends one small script, once: it asks the dashboard's frame route
(:mod:`dashboards.frames`, ``GET /ghost/frames?episode=…&step=…``) for each step's strip — every
image of the step side by side in one JPEG, overlays drawn — keeps :data:`AHEAD_S` of them
requested and decoded ahead (off the page's main thread), and draws each onto its canvases at
the recording's rate. A frame that is late is skipped, never waited for: the page keeps real time.

The script is this module's constant; the episode's values go in as JSON data, never as text.
"""

from __future__ import annotations

import json
import time
from collections.abc import MutableMapping
from dataclasses import dataclass
from html import escape
from typing import Any

AHEAD_S = 1.0      # frames requested ahead of the one shown: enough to hide a slow request
MAX_IN_FLIGHT = 4  # requests open at once: a server slower than the recording is skipped, not queued up
MAX_FAILURES = 15  # frames in a row that could not be loaded before the player stops and says so

SCRIPT = """<div class="ghost-player" id="__ID__">
<p data-testid="ghost-player-step" style="font-size:0.875rem;opacity:0.7;margin:0 0 4px 0">buffering …</p>
<div style="display:flex;gap:8px;flex-wrap:wrap">__FIGURES__</div>
</div>
<script>
(() => {
  const d = __DATA__;
  const root = document.getElementById(d.id);
  if (!root) return;
  const canvases = [...root.querySelectorAll('canvas')], label = root.querySelector('[data-testid="ghost-player-step"]');
  const ctxs = canvases.map(c => c.getContext('2d'));
  const frames = new Map();  // position (not wrapped at the episode's end) -> {img, ready, failed}
  const stepOf = p => ((p % d.num_steps) + d.num_steps) % d.num_steps;
  const inFlight = () => { let n = 0; for (const f of frames.values()) if (!f.ready && !f.failed) n += 1; return n; };
  const want = p => {  // requested in order, at most MAX_IN_FLIGHT at once: a slow server is never queued up
    if (frames.has(p) || inFlight() >= d.max_in_flight) return;
    const f = {img: new Image(), ready: false, failed: false};
    f.img.decoding = 'async';
    f.img.src = `${d.url}&step=${stepOf(p)}`;
    f.img.decode().then(() => { f.ready = true; }, () => { f.failed = true; });  // decoded off the main thread
    frames.set(p, f);
  };
  const drop = p => { const f = frames.get(p); if (f) { f.img.src = ''; frames.delete(p); } };
  const ahead = Math.max(2, Math.round(d.fps * d.ahead_s));
  let t0 = null, shown = d.start - 1, failures = 0;
  const stop = why => { label.textContent = why; clearInterval(timer); for (const p of [...frames.keys()]) drop(p); };
  const draw = p => {
    const img = frames.get(p).img;
    d.tiles.forEach(([x, w], c) => ctxs[c].drawImage(img, x, 0, w, d.height, 0, 0, w, d.height));
    const k = stepOf(p);
    label.textContent = `${d.title}step ${k} · t = ${d.times[k].toFixed(2)} s · playing`;
    shown = p;
  };
  const tick = () => {
    if (!root.isConnected) { stop(''); return; }  // paused: the page dropped the player
    const now = performance.now();
    if (t0 === null) {  // buffering: the clock starts with the first frame decoded
      for (let k = 0; k < ahead; k++) want(d.start + k);
      const first = frames.get(d.start);
      if (first.failed) { stop(`step ${stepOf(d.start)}: the frame could not be loaded; pause and play again`); return; }
      if (!first.ready) return;
      t0 = now;
    }
    const target = d.start + Math.floor((now - t0) * d.fps / 1000);
    for (let p = target; p > shown; p--) {  // the newest decoded frame up to the clock's: late ones are skipped
      if (frames.get(p)?.ready) { draw(p); failures = 0; break; }
    }
    for (const [p, f] of [...frames.entries()]) {
      if (p < target && p !== shown) { if (f.failed) failures += 1; drop(p); }  // past: never shown now
    }
    if (failures > d.max_failures) { stop(`frames could not be loaded (${failures} in a row); pause and play again`); return; }
    for (let k = 0; k < ahead; k++) want(target + k);
  };
  const timer = setInterval(tick, 500 / d.fps);
  tick();
})();
</script>"""


@dataclass(frozen=True)
class Tile:
    """One image of a step's strip: its columns ``x`` .. ``x + width_px - 1`` and caption."""

    x: int
    width_px: int
    caption: str


def html(frame_url: str, tiles: list[Tile], height_px: int, start: int, times_s: list[float], fps: float,
         title: str = "") -> str:
    """The player: from step ``start`` at ``fps``, frames from ``frame_url`` (a URL ending in query
    parameters, to which ``&step=K`` is added), each a strip of ``tiles`` ``height_px`` high;
    ``times_s[k]`` is step k's time."""
    if not tiles or not times_s or not 0 <= start < len(times_s):
        raise ValueError("the player needs at least one image and a start step inside the episode")
    pid = f"ghost-player-{time.monotonic_ns()}"
    data = {"id": pid, "url": frame_url, "fps": float(fps), "ahead_s": AHEAD_S, "max_in_flight": MAX_IN_FLIGHT,
            "max_failures": MAX_FAILURES, "num_steps": len(times_s),
            "start": int(start), "times": [float(t) for t in times_s], "title": title, "height": int(height_px),
            "tiles": [[t.x, t.width_px] for t in tiles]}
    figures = "".join(
        f'<figure style="margin:0;flex:1 1 0;min-width:160px"><canvas width="{t.width_px}" height="{int(height_px)}" '
        f'style="width:100%" aria-label="{escape(t.caption)}"></canvas>'
        f'<figcaption style="font-size:0.8rem;opacity:0.7">{escape(t.caption)}</figcaption></figure>'
        for t in tiles)
    # a ``<`` inside the script (``</script>``, ``<!--``) could end it early: JSON spells it \u003c
    payload = json.dumps(data).replace("<", "\\u003c")
    return SCRIPT.replace("__ID__", pid).replace("__FIGURES__", figures).replace("__DATA__", payload)


# Session key of playback: (episode id, step it started at, monotonic time the player was sent, fps).
PLAY_KEY = "_play"


def started(state: MutableMapping[str, Any], episode_id: str, step: int, now_s: float, fps: float) -> None:
    """Note a player sent to the page at ``now_s``, from ``step``."""
    state[PLAY_KEY] = (episode_id, int(step), float(now_s), float(fps))


def clock_step(state: MutableMapping[str, Any], episode_id: str, num_steps: int, now_s: float) -> int | None:
    """Where the player of ``episode_id`` has reached at ``now_s`` on its clock (which starts as the
    player is sent; the page's own starts with its first frame, a fraction of a second later, so
    this is at most that far ahead); None without one (playback of another episode counts as none)."""
    held = state.get(PLAY_KEY)
    if held is None or held[0] != episode_id:
        return None
    _, step, sent_s, fps = held
    return (step + int(max(now_s - sent_s, 0.0) * fps)) % max(num_steps, 1)


def resume_step(state: MutableMapping[str, Any], episode_id: str, playing: bool, num_steps: int,
                now_s: float) -> int | None:
    """Paused after playing: the step the player had reached (:func:`clock_step`), and playback
    ends; while playing or without playback: None (the slider's own). Playback of another episode
    (switched while playing) is dropped, never applied to this one."""
    held = state.get(PLAY_KEY)
    if held is None or (playing and held[0] == episode_id):
        return None
    step = clock_step(state, episode_id, num_steps, now_s)
    del state[PLAY_KEY]
    return step
