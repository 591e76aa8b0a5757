"""The mp4 side of LeRobot datasets, with PyAV (``av``): frames encoded and decoded one at a time.

A camera's frames go into ``videos/observation.images.<camera>/chunk-XXX/file-YYY.mp4``, episode
after episode in one stream (LeRobot v3.0's layout): frame ``n`` of a file has presentation time
``n / fps``, and an episode is the span ``[from_timestamp, to_timestamp)`` of its file
(``meta/episodes`` columns ``videos/<key>/{chunk_index,file_index,from_timestamp,to_timestamp}``).
A file is closed once it holds ``VIDEO_FILES_SIZE_MB``; an episode never spans two files.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from ghost_logs.errors import GhostError

VIDEO_CODECS = ("h264", "av1")
VIDEO_CHOICES = (*VIDEO_CODECS, "images")
DEFAULT_VIDEO = "h264"
VIDEO_FILES_SIZE_MB = 500  # LeRobot's default for exports
GOP = 2                    # a key frame every 2 frames, as LeRobot writes: random access decodes <= 2 frames


@dataclass(frozen=True)
class Codec:
    """One ``--video`` choice: FFmpeg encoder, its quality option and value, and the name LeRobot's info uses."""

    encoder: str
    crf: int
    pix_fmt: str
    options: tuple[tuple[str, str], ...]
    name: str


# CRF: h264 12 gives >= 40 dB mean PSNR on the sim's camera frames down to 64x48 (docs/interop.md, Codecs)
CODECS = {
    # 4:4:4: halving the colour resolution alone costs camera frames 30 dB at their edges
    "h264": Codec("libx264", 12, "yuv444p", (("preset", "medium"),), "h264"),
    # SVT-AV1 encodes 4:2:0 only (LeRobot's default codec and format); needs even frame sizes
    "av1": Codec("libsvtav1", 20, "yuv420p", (("preset", "8"),), "av1"),
}


def require_av(what: str, error: type[GhostError] = GhostError) -> None:
    try:
        import av  # noqa: F401
    except ModuleNotFoundError:
        raise error(f"{what} needs PyAV, which is not installed in this environment; install it "
                    "(pip install av), or export with --video images (lossless PNG frames in the Parquet rows)") from None


def check_mp4(path: Path, error: type[GhostError]) -> None:
    """Refuse a missing or plainly damaged mp4 (no ``ftyp`` box at its head) before anything is written."""
    try:
        with open(path, "rb") as f:
            head = f.read(12)
    except FileNotFoundError:
        raise error(f"{path}: missing video file; re-download the dataset (its info.json names it)") from None
    if len(head) < 12 or head[4:8] != b"ftyp":
        raise error(f"{path}: not an MP4 file (no 'ftyp' box at its start: truncated or damaged); re-download "
                    "the dataset")


def probe_mp4(path: Path, error: type[GhostError]) -> None:
    """Refuse an mp4 FFmpeg cannot open as a video (a cut-off file has no index at its end)."""
    import av

    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise error(f"{path}: holds no video stream; re-download the dataset")
    except av.error.FFmpegError as exc:
        raise error(f"{path}: not a readable MP4 video ({exc.__class__.__name__}: {exc.strerror or exc}): truncated "
                    "or damaged; re-download the dataset") from None


def feature_info(codec: str, fps: float) -> dict[str, Any]:
    """The ``info`` of a ``video`` feature in info.json, with the keys LeRobot's own writer puts there."""
    return {"video.fps": fps, "video.codec": CODECS[codec].name, "video.pix_fmt": CODECS[codec].pix_fmt,
            "video.is_depth_map": False, "video.channels": 3, "has_audio": False}


class Mp4Track:
    """One camera's mp4 files, written episode after episode: ``begin()``, ``add(rgb)`` per frame, ``end()``."""

    def __init__(self, root: Path, key: str, template: str, codec: str, fps: float, hw: tuple[int, int]) -> None:
        self.root, self.key, self.template, self.codec, self.hw = root, key, template, CODECS[codec], hw
        self.rate = Fraction(fps).limit_denominator(1001)
        self.number = -1            # file number (0-based) of the open file
        self.container: Any = None
        self.stream: Any = None
        self.frames = 0             # frames in the open file
        self.bytes = 0              # encoded bytes in the open file
        self.start = 0

    def _open(self) -> None:
        import av

        from ghost_logs.interop.lerobot.layout import chunk_of

        self.close()
        self.number += 1
        chunk, file = chunk_of(self.number)
        path = self.root / self.template.format(video_key=self.key, chunk_index=chunk, file_index=file)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.container = av.open(str(path), "w")
        options = {"crf": str(self.codec.crf), "g": str(GOP), **dict(self.codec.options)}
        self.stream = self.container.add_stream(self.codec.encoder, rate=self.rate, options=options)
        self.stream.pix_fmt = self.codec.pix_fmt
        self.stream.height, self.stream.width = self.hw
        self.frames = self.bytes = 0

    def begin(self) -> None:
        if self.container is None or self.bytes > VIDEO_FILES_SIZE_MB * 1e6:
            self._open()
        self.start = self.frames

    def add(self, rgb: np.ndarray) -> None:
        """Encode one (H, W, 3) uint8 RGB frame."""
        import av

        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        frame.pts = self.frames  # in 1 / fps: frame n of the file shows at n / fps
        self._mux(self.stream.encode(frame))
        self.frames += 1

    def _mux(self, packets: list[Any]) -> None:
        for p in packets:
            self.bytes += p.size
        self.container.mux(packets)

    def end(self) -> dict[str, Any]:
        """This episode's ``meta/episodes`` columns."""
        from ghost_logs.interop.lerobot.layout import chunk_of

        chunk, file = chunk_of(self.number)
        k = f"videos/{self.key}"
        return {f"{k}/chunk_index": chunk, f"{k}/file_index": file,
                f"{k}/from_timestamp": float(self.start / self.rate), f"{k}/to_timestamp": float(self.frames / self.rate)}

    def close(self) -> None:
        if self.container is not None:
            try:
                self._mux(self.stream.encode(None))  # flush the encoder's delayed frames
            finally:
                self.container.close()
                self.container = None


def read_frames(path: Path, from_s: float, count: int, fps: float, error: type[GhostError],
                what: str) -> Iterator[np.ndarray]:
    """The ``count`` frames of ``path`` from time ``from_s`` on, as (H, W, 3) uint8 RGB, decoded one at a time.

    A frame belongs from its presentation time on; the first taken is the first at or after ``from_s``
    (half a frame's tolerance). A file that cannot be opened or decoded, or ends early, raises ``error``
    naming it."""
    import av

    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise error(f"{path}: holds no video stream; re-download the dataset")
            stream = container.streams.video[0]
            if from_s > 0 and stream.time_base:
                container.seek(int(from_s / stream.time_base), stream=stream, backward=True, any_frame=False)
            n = 0
            for frame in container.decode(stream):
                if frame.time is not None and frame.time < from_s - 0.5 / fps:
                    continue
                yield frame.to_ndarray(format="rgb24")
                n += 1
                if n == count:
                    return
    except av.error.FFmpegError as exc:
        raise error(f"{path}: cannot be decoded ({exc.__class__.__name__}: {exc.strerror or exc}) while reading "
                    f"{what}; the file is damaged — re-download the dataset") from None
    raise error(f"{path}: ends after {n} of {what}'s {count} frames (from {from_s:.3f} s): truncated or damaged; "
                "re-download the dataset")
