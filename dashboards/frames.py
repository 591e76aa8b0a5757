"""The frame route of playback: ``GET /ghost/frames?episode=<id>&step=<k>[&b=<id>]&ov=<flags>`` answers
one JPEG, every image of the step side by side (each camera's colour and depth, overlays drawn,
then the second episode's at the same step, held at its last), the strip the player's canvases
cut up (:mod:`dashboards.player`).

Served by the dashboard's own server (:mod:`dashboards.server`), same origin as the page: no other
port, and it works behind whatever proxy serves the page. It reads episodes only through the
catalog by id: no path comes from the request. Composed strips are kept a while (a looping
playback asks for the same steps again).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from urllib.parse import urlencode

import numpy as np
import streamlit as st

from dashboards.links import under_base
from ghost_logs.analysis.episode_view import EpisodeView, Overlays
from ghost_logs.errors import GhostError

ROUTE = "/ghost/frames"
JPEG_QUALITY = 85
CACHE_BYTES = 64 * 2**20  # composed strips kept: ~10 s of a 3-camera RGB-D episode at 320 px
MAX_WIDTH_PX = 1280       # display width a request may ask for (the page asks 320): bounds a strip's memory
COMPOSING = 2             # strips composed at once: requests beyond wait (the route's threads are many)
OVERLAY_FLAGS = ("keypoints", "subgoal", "heatmap", "gmm")  # the order of the ``ov`` parameter's 0/1s


def overlay_flags(ov: Overlays) -> str:
    return "".join("1" if getattr(ov, name) else "0" for name in OVERLAY_FLAGS)


def parse_overlays(flags: str, display_width_px: int) -> Overlays:
    if len(flags) != len(OVERLAY_FLAGS) or set(flags) - {"0", "1"}:
        raise GhostError(f"ov={flags[:16]!r}: expected {len(OVERLAY_FLAGS)} characters 0/1 "
                         f"({', '.join(OVERLAY_FLAGS)})")
    return Overlays(**{name: f == "1" for name, f in zip(OVERLAY_FLAGS, flags, strict=True)},
                    display_width_px=display_width_px)


def route_path(base_url_path: str) -> str:
    """Where the route is served: :data:`ROUTE` under Streamlit's ``server.baseUrlPath``."""
    return under_base(base_url_path, ROUTE)


def frame_url(base_url_path: str, episode_id: str, other_id: str | None, ov: Overlays) -> str:
    """The route's URL for an episode (the player adds ``&step=K``)."""
    query = {"episode": episode_id, **({"b": other_id} if other_id else {}), "ov": overlay_flags(ov),
             "w": str(ov.display_width_px)}
    return f"{route_path(base_url_path)}?{urlencode(query)}"


def images(view: EpisodeView, step: int, ov: Overlays, prefix: str = "") -> list[tuple[str, np.ndarray]]:
    """(caption, rgb (H, W, 3) uint8) of every image of ``step``: each calibrated camera's colour,
    then its depth when the camera has a depth stream. The list is the same at every step (the
    player cuts every strip by the first one's layout): an image missing at this step is black."""
    got = {f.camera: f for f in view.frames(step, ov)}
    out = []
    for cam in view.cameras.iter_rows(named=True):
        f = got.get(cam["camera"])
        scale = max(ov.display_width_px / cam["width_px"], 1.0)
        blank = np.zeros((round(cam["height_px"] * scale), round(cam["width_px"] * scale), 3), np.uint8)
        out.append((f"{prefix}{cam['camera']} (colour)", blank if f is None else f.rgb))
        if cam["has_depth"]:
            depth = None if f is None else f.depth_rgb
            out.append((f"{prefix}{cam['camera']} depth (turbo, near blue)", blank if depth is None else depth))
    return out


def strip_images(view: EpisodeView, other: EpisodeView | None, step: int,
                 ov: Overlays) -> list[tuple[str, np.ndarray]]:
    """The images of one strip: ``view``'s at ``step``, then ``other``'s at the same step (held at
    its last; none of an episode without steps)."""
    out = images(view, step, ov)
    if other is not None and other.num_steps > 0:
        out += images(other, min(step, other.num_steps - 1), ov, prefix="B · ")
    return out


def layout(imgs: list[tuple[str, np.ndarray]]) -> tuple[list[tuple[int, int, str]], int]:
    """Where each image goes in the strip: (x, width, caption) at a common height (the first's)."""
    if not imgs:
        raise GhostError("this episode has no camera image to play")
    height = int(imgs[0][1].shape[0])
    tiles, x = [], 0
    for caption, rgb in imgs:
        w = max(1, round(rgb.shape[1] * height / rgb.shape[0]))
        tiles.append((x, w, caption))
        x += w
    return tiles, height


def encode_strip(imgs: list[tuple[str, np.ndarray]], tiles: list[tuple[int, int, str]], height: int) -> bytes:
    """The images side by side, where :func:`layout` put them, as one JPEG."""
    import cv2

    strip = np.zeros((height, tiles[-1][0] + tiles[-1][1], 3), np.uint8)
    for (x, w, _), (_, rgb) in zip(tiles, imgs, strict=True):
        strip[:, x:x + w] = rgb if rgb.shape[:2] == (height, w) else cv2.resize(rgb, (w, height),
                                                                                  interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(strip, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:  # cv2 fails only on an empty or malformed array, which the layout never makes
        raise GhostError("the frame strip could not be JPEG-encoded")
    return buf.tobytes()


Strip = tuple[bytes, list[tuple[int, int, str]], int]  # JPEG, its tiles (x, width, caption), height


class StripCache:
    """Composed strips by key, the oldest dropped beyond ``max_bytes``; safe across request threads."""

    def __init__(self, max_bytes: int = CACHE_BYTES) -> None:
        self.max_bytes = max_bytes
        self._items: OrderedDict[tuple, Strip] = OrderedDict()
        self._size = 0
        self._lock = threading.Lock()

    def get(self, key: tuple) -> Strip | None:
        with self._lock:
            item = self._items.get(key)
            if item is not None:
                self._items.move_to_end(key)
            return item

    def put(self, key: tuple, item: Strip) -> None:
        with self._lock:
            if key in self._items:
                return
            self._items[key] = item
            self._size += len(item[0])
            while self._size > self.max_bytes and len(self._items) > 1:
                self._size -= len(self._items.popitem(last=False)[1][0])


@st.cache_resource(show_spinner=False)
def _strips() -> StripCache:
    """The process's strip cache (a Streamlit resource: one per server, shared by its sessions)."""
    return StripCache()


@st.cache_resource(show_spinner=False)
def _composing() -> threading.BoundedSemaphore:
    """At most :data:`COMPOSING` strips composed at once in the process, whatever the request count."""
    return threading.BoundedSemaphore(COMPOSING)


def compose(ws_name: str, version: tuple[int, int], view: EpisodeView, other: EpisodeView | None, step: int,
            ov: Overlays) -> Strip:
    """The strip of ``step`` (JPEG), its tiles and height; kept in the process's cache."""
    key = (ws_name, version, view.episode_id, other.episode_id if other else None, step, overlay_flags(ov),
           ov.display_width_px)
    item = _strips().get(key)
    if item is None:
        with _composing():
            imgs = strip_images(view, other, step, ov)
            tiles, height = layout(imgs)
            item = (encode_strip(imgs, tiles, height), tiles, height)
        _strips().put(key, item)
    return item


def requested(query: dict[str, str]) -> tuple[str, str | None, int, Overlays]:
    """(episode id, second episode id or None, step, overlays) of a frame request; what is malformed
    is a :class:`GhostError` naming the parameter."""
    episode = query.get("episode", "")
    if not episode:
        raise GhostError("episode=<id> is missing")
    try:
        step = int(query.get("step", ""))
        width = int(query.get("w", "320"))
    except ValueError:
        raise GhostError(f"step={query.get('step', '')[:16]!r} and w={query.get('w', '')[:16]!r} must be "
                         "integers") from None
    if not 64 <= width <= MAX_WIDTH_PX:
        raise GhostError(f"w={width}: the display width is 64..{MAX_WIDTH_PX} px")
    return episode, query.get("b") or None, step, parse_overlays(query.get("ov", ""), width)


def endpoint(request):  # noqa: ANN001, ANN201 - starlette Request -> Response (a sync route: run in a thread)
    """The route's handler: 200 with the strip, 400 for a malformed request, 404 for an episode or
    step the catalog does not hold (the body says which, in one line)."""
    from starlette.responses import PlainTextResponse, Response

    from dashboards.context import cached_view, catalog_version, workspace

    try:
        episode, other_id, step, ov = requested(dict(request.query_params))
    except GhostError as exc:
        return PlainTextResponse(str(exc), status_code=400)
    try:
        ws = workspace()
        version = catalog_version(ws)
        view = cached_view(ws.name, version, episode)
        other = cached_view(ws.name, version, other_id) if other_id else None
        data, _, _ = compose(ws.name, version, view, other, step, ov)
    except (GhostError, OSError) as exc:
        return PlainTextResponse(str(exc), status_code=404)
    return Response(data, media_type="image/jpeg", headers={"Cache-Control": "private, max-age=5"})
