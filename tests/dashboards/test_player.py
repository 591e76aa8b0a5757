"""Playback: the frame route answers each step's strip of composed images (checked against the
episode view's own images, decoded back from the JPEG), refuses malformed or unknown requests in
one line, and the player page carries the episode as data; a pause lands where the clock is."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import polars as pl
import pytest

from dashboards import frames, player
from ghost_logs.analysis.episode_view import EpisodeView, Overlays
from ghost_logs.catalog.catalog import Catalog


def _payload(page_html: str) -> dict:
    return json.loads(re.search(r"const d = (\{.*?\});\n", page_html, re.S).group(1))


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return 10 * np.log10(255.0 ** 2 / max(mse, 1e-12))


def _rollout(cat: Catalog) -> EpisodeView:
    eid = cat.episodes(columns=["episode_id", "path"]).filter(
        pl.col("path").str.contains("oracle-mug-in-bin-900"))["episode_id"][0]
    return EpisodeView(cat, eid)


def test_a_strip_holds_every_image_of_the_step_as_composed(template_ws):
    ov = Overlays(display_width_px=320)
    with Catalog(template_ws) as cat:
        view = _rollout(cat)
        data, tiles, height = frames.compose("t", (0, 0), view, None, 4, ov)
        want = [(f.camera, f.rgb, f.depth_rgb) for f in view.frames(4, ov)]
        view.close()
    got = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]  # JPEG -> RGB
    expected = [img for _, rgb, depth in want for img in (rgb, depth) if img is not None]
    assert len(tiles) == len(expected) >= 3 and got.shape[0] == height
    assert [c for _, _, c in tiles][0] == f"{want[0][0]} (colour)"
    for (x, w, caption), img in zip(tiles, expected, strict=True):
        assert img.shape[:2] == (height, w), caption
        # the same picture, JPEG-close (q85 of a nearest-upscaled render: ~27 dB); RGB order kept
        assert _psnr(got[:, x:x + w], img) > 24.0 > _psnr(got[:, x:x + w, ::-1], img) + 3, caption
    assert got.shape[1] == tiles[-1][0] + tiles[-1][1]


def test_the_frame_route_answers_strips_and_refuses_bad_requests(template_ws, monkeypatch):
    from starlette.applications import Starlette
    from starlette.routing import Route
    from starlette.testclient import TestClient

    monkeypatch.setenv("GHOST_WORKSPACE", str(template_ws))
    monkeypatch.setattr("sys.argv", ["app.py"])
    with Catalog(template_ws) as cat:
        view = _rollout(cat)
        eid, n = view.episode_id, view.num_steps
        want = view.frames(n - 1, Overlays())[0].rgb
        view.close()
    client = TestClient(Starlette(routes=[Route(frames.ROUTE, frames.endpoint)]))
    url = frames.frame_url("", eid, None, Overlays())
    ok = client.get(f"{url}&step={n - 1}")
    assert ok.status_code == 200 and ok.headers["content-type"] == "image/jpeg"
    got = cv2.imdecode(np.frombuffer(ok.content, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    assert _psnr(got[:, :want.shape[1]], want) > 24.0
    for query, status, message in [
        (f"{url}&step={n}", 404, "out of range"),
        (f"{url}&step=-1", 404, "out of range"),
        (f"{url}&step=1e9", 400, "must be integers"),
        (f"{frames.ROUTE}?episode=nope&ov=1101&step=0", 404, "not in the catalog"),
        (f"{frames.ROUTE}?episode={eid}&ov=11%3Cb%3E&step=0", 400, "expected 4 characters"),
        (f"{frames.ROUTE}?ov=1101&step=0", 400, "episode=<id> is missing"),
        (f"{url.replace('w=320', 'w=99999')}&step=0", 400, f"64..{frames.MAX_WIDTH_PX}"),
    ]:
        r = client.get(query)
        assert r.status_code == status and message in r.text and "\n" not in r.text.strip(), (query, r.text)


def test_frame_urls_follow_the_base_path_and_carry_the_overlays():
    ov = Overlays(keypoints=True, subgoal=False, heatmap=True, gmm=False, display_width_px=480)
    assert frames.frame_url("", "e1", None, ov) == "/ghost/frames?episode=e1&ov=1010&w=480"
    assert frames.frame_url("/lab/", "e 1", "e2", ov).startswith("/lab/ghost/frames?episode=e+1&b=e2&")
    back = frames.parse_overlays("1010", 480)
    assert back == ov


def test_the_player_page_carries_the_episode_as_data_never_as_markup():
    evil = "</script><script>alert(1)</script><b>"
    tiles = [player.Tile(0, 320, evil), player.Tile(320, 320, "wrist (colour)")]
    page_html = player.html("/ghost/frames?episode=e&ov=1101&w=320", tiles, 240, 3, [k / 15 for k in range(10)],
                            15.0, title=evil)
    assert page_html.count("<script>") == 1 and page_html.count("</script>") == 1 and "<b>" not in page_html
    data = _payload(page_html)
    assert data["title"] == evil and data["start"] == 3 and data["num_steps"] == 10 and data["fps"] == 15.0
    assert data["tiles"] == [[0, 320], [320, 320]] and data["height"] == 240
    assert page_html.count("<canvas") == 2
    with pytest.raises(ValueError, match="start step"):
        player.html("/x?", tiles, 240, 10, [0.0] * 10, 15.0)


def test_a_pause_lands_where_the_players_clock_is():
    """Pause after playing: the step the clock reached (one step per 1/fps since the player was
    sent, wrapping at the episode's end). Switching episode while playing drops the old playback,
    so neither the new episode's start nor its pause lands on a step of the old one."""
    state: dict = {}
    player.started(state, "A", 40, 100.0, 15.0)
    assert player.resume_step(state, "A", True, 120, 100.5) is None and state  # still playing: the slider's own
    assert player.clock_step(state, "A", 120, 100.5) == 47
    assert player.clock_step(state, "A", 50, 100.5) == 47 % 50  # around the end
    assert player.resume_step(state, "A", False, 120, 100.5) == 47 and not state  # paused: playback ends
    player.started(state, "A", 40, 100.0, 15.0)
    assert player.clock_step(state, "B", 60, 101.0) is None
    assert player.resume_step(state, "B", True, 60, 101.0) is None and not state  # A's playback dropped
    player.started(state, "A", 40, 100.0, 15.0)
    assert player.resume_step(state, "B", False, 60, 100.5) is None and not state  # B's slider stays
