"""``ghost export lerobot``: a split's episodes as a LeRobot v3.0 dataset.

Episodes are read one step at a time (``EpisodeReader.iter_steps``), each as a task of its own
(:func:`read_episode`: in this process, ``--workers`` processes or Ray tasks); this process writes
them in split order. An episode's rows and colour frames are held until they are written (one
Parquet row group), so memory is bounded by the longest episode times the episodes in flight
(one, or two per worker).
Everything is written into a hidden folder beside the output and renamed at the end: a failure
leaves no dataset, whole or half.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ghost_logs import storage
from ghost_logs.errors import GhostError
from ghost_logs.executors import ExecutorSpec, Task, open_executor
from ghost_logs.interop.lerobot import features as F
from ghost_logs.interop.lerobot import layout as L
from ghost_logs.interop.lerobot.video import (
    CODECS,
    DEFAULT_VIDEO,
    GOP,
    VIDEO_CHOICES,
    VIDEO_FILES_SIZE_MB,
    Mp4Track,
    require_av,
)
from ghost_logs.log.records import CameraSpec
from ghost_logs.storage import StorageError
from ghost_logs.workspace import Workspace, find_remote_episodes

PARTS = ("train", "val", "all")


@dataclass
class ExportResult:
    out: Path | str  # a URL when exported to object storage
    episodes: int
    frames: int


def camera_dict(cam: CameraSpec, has_depth: bool) -> dict[str, Any]:
    """A camera's calibration in the calibration-file form ``ghost ingest`` reads back."""
    d: dict[str, Any] = {"K": cam.K.tolist(), "D": cam.D.tolist(), "width": cam.width, "height": cam.height,
                         "parent_frame": cam.parent_frame, "has_depth": has_depth}
    if cam.fixed:
        d["T_world_optical"] = cam.T_world_optical.tolist()
    else:
        d["T_parent_optical"] = cam.T_parent_optical.tolist()
    return d


def _entries(ws: Workspace, split_name: str, part: str) -> tuple[Any, list[dict[str, Any]]]:
    from ghost_logs.catalog.splits import load_split

    if part not in PARTS:
        raise L.ExportError(f"--part {part!r} is not one of {', '.join(PARTS)}")
    split = load_split(ws, split_name)
    entries = split.episodes if part == "all" else [e for e in split.episodes if e["split"] == part]
    if not entries:
        raise L.ExportError(f"split {split_name!r} has no {part} episodes; choose --part all or another split")
    listed = find_remote_episodes(ws) if ws.remote else {}  # one listing, not a lookup per episode
    for e in entries:
        p = ws.resolve(e["path"])
        st = listed.get(e["path"]) if ws.remote else storage.stat(p)
        if st is None:
            raise L.ExportError(f"{p}: episode of split {split_name!r} is missing; `ghost split check {split_name}`")
        if st.size_bytes != e["size_bytes"]:
            raise L.ExportError(f"{p}: changed since split {split_name!r} was made (size differs); the export would "
                                f"not be the split — `ghost split check {split_name}`, then make a new split")
    return split, entries


def _layout(first: Path, cameras: Sequence[str] | None) -> tuple[F.Layout, float]:
    from ghost_logs.log.reader import EpisodeReader

    with EpisodeReader(first) as r:
        step = next(r.iter_steps(0, 1, images=False))
        fps = r.record.info.fps
        names = list(r.cameras) if cameras is None else list(cameras)
        unknown = [c for c in names if c not in r.cameras]
        if unknown:
            raise L.ExportError(f"--cameras {', '.join(unknown)}: not in {first} (it has {', '.join(r.cameras) or 'none'})")
        cams = {c: (r.cameras[c].height, r.cameras[c].width) for c in names}
        depth = tuple(c for c in names if r.cameras[c].has_depth)
    if step.joints is not None:
        return F.Layout("joints", list(step.joints.names), cams, depth), fps
    return F.Layout("keypoints", list(F.KEYPOINT_STATE_NAMES), cams, depth), fps


class _DataFiles:
    """Parquet data files of the dataset: a new one once the open one holds DATA_FILES_SIZE_MB."""

    def __init__(self, root: Path, schema: Any) -> None:
        self.root, self.schema = root, schema
        self.number = -1
        self.writer: Any = None
        self.path: Path | None = None

    def write(self, table: Any) -> tuple[int, int]:
        import pyarrow.parquet as pq

        if self.writer is None or self.path.stat().st_size > L.DATA_FILES_SIZE_MB * 1e6:
            self.close()
            self.number += 1
            self.path = self.root / L.data_path(*L.chunk_of(self.number))
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(self.path, self.schema)
        self.writer.write_table(table)
        return L.chunk_of(self.number)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def _step_labels(num_steps: int, subgoals: list[Any], outcomes: list[Any]) -> tuple[list[tuple[int, str]], np.ndarray]:
    """Per step: the sub-goal (index, label) it heads for (-1, "" after the last) and its outcome event."""
    heads = []
    order = sorted(subgoals, key=lambda s: (s.step, s.index))
    j = 0
    for k in range(num_steps):
        while j < len(order) and order[j].step < k:
            j += 1
        heads.append((order[j].index, order[j].label) if j < len(order) else (-1, ""))
    events = np.full(num_steps, F.NO_OUTCOME, dtype=np.int64)
    for o in outcomes:
        if 0 <= o.step < num_steps:
            events[o.step] = F.SUCCEEDED if o.success else F.FAILED
    return heads, events


def _ghost_line(reader: Any, entry: dict[str, Any], layout: F.Layout, small: Any) -> dict[str, Any]:
    """The episode's line of ghost/episodes.jsonl, but its ``episode_index`` (the writer's to give)."""
    first = next(reader.iter_steps(0, 1, images=False))
    return {
        "episode_id": reader.record.episode_id, "source_path": entry["path"],
        "sha256": entry["sha256"], "split": entry["split"], "record": reader.record.as_dict(),
        "keypoint_source": first.keypoint_source,
        "cameras": {c: camera_dict(reader.cameras[c], c in layout.depth) for c in layout.cameras},
        "subgoals": [{**asdict(s), "keypoints": s.keypoints.tolist()} for s in small.subgoals],
        "outcomes": [asdict(o) for o in small.outcomes],
        "goal_predictions": [{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in asdict(g).items()}
                             for g in small.goal_predictions],
        "language": [[t, s] for t, s in small.language],
    }


def _check_episode(reader: Any, path: Path, layout: F.Layout, fps: float) -> None:
    if reader.record.info.fps != fps:
        raise L.ExportError(f"{path}: {reader.record.info.fps} fps, the split's first episode {fps}; a LeRobot dataset "
                            "has one fps — make a split of one rate (--where 'fps = ...')")
    for c, (h, w) in layout.cameras.items():
        cam = reader.cameras.get(c)
        if cam is None or (cam.height, cam.width) != (h, w):
            raise L.ExportError(f"{path}: camera {c!r} is missing or not {w}x{h} as in the first episode; choose "
                                "--cameras the episodes share")


# Columns only the writer knows: where the episode lands among the others.
PLACED = ("episode_index", "index", "task_index")


@dataclass
class EpisodeData:
    """One episode read for the dataset, independent of the others (a task of its own: see
    :func:`read_episode`): its rows (``PLACED`` columns still 0 / the frame index), the
    per-channel colour sums (sum, sum of squares, min, max) per camera, the colour frames the mp4
    files get (``(T, H, W, 3)`` uint8 per camera; none for ``--video images``), its task text and
    its line of ghost/episodes.jsonl."""

    table: Any
    img: dict[str, list[np.ndarray]]
    frames: dict[str, np.ndarray]
    text: str
    ghost: dict[str, Any]


def read_episode(path: Path, entry: dict[str, Any], layout: F.Layout, fps: float) -> EpisodeData:
    """Read one episode of the split into its rows, stats and frames (runs where the executor puts it)."""
    import pyarrow as pa

    from ghost_logs.log.reader import EpisodeReader

    with EpisodeReader(path) as r:
        _check_episode(r, path, layout, fps)
        small = r.small_topics()
        heads, events = _step_labels(r.num_steps, small.subgoals, small.outcomes)
        t0 = int(r.step_times_ns[0])
        rows: list[dict[str, Any]] = []
        img = {c: [np.zeros(3), np.zeros(3), np.ones(3), np.zeros(3)] for c in layout.cameras}
        frames: dict[str, list[np.ndarray]] = {c: [] for c in layout.cameras} if layout.video != "images" else {}
        for step in r.iter_steps():
            _check_step(step, path, layout)
            row = F.step_row(step, layout, heads[step.index], int(events[step.index]))
            row.update(timestamp=np.float32((step.log_time_ns - t0) / 1e9), frame_index=step.index,
                       episode_index=0, index=step.index, task_index=0)
            rows.append(row)
            _add_frames(step, img, frames)
        table = pa.Table.from_pylist(rows, schema=F.arrow_schema(layout.features()))
        return EpisodeData(table, img, {c: np.stack(f) for c, f in frames.items()},
                           r.record.info.instruction or r.record.info.task, _ghost_line(r, entry, layout, small))


def _check_step(step: Any, path: Path, layout: F.Layout) -> None:
    if layout.state_kind == "joints" and (step.joints is None or len(step.joints.position) != len(layout.state_names)):
        raise L.ExportError(f"{path}: step {step.index} has no joint state of {len(layout.state_names)} "
                            "joints as the first episode; make a split of one embodiment")
    missing = [c for c in layout.cameras if c not in step.color] + [c for c in layout.depth if c not in step.depth_mm]
    if missing:
        raise L.ExportError(f"{path}: step {step.index} has no frame of camera(s) {', '.join(missing)}; "
                            "export without them (--cameras)")


def _write_episode(ctx: _Ctx, ep: EpisodeData, index: int) -> int:
    """Place episode ``index`` after the ones written: its rows (one row group), frames and meta rows;
    returns its length."""
    import pyarrow as pa

    n = ep.table.num_rows
    task_index = ctx.tasks.setdefault(ep.text, len(ctx.tasks))
    table = ep.table
    placed = {"episode_index": np.full(n, index), "index": ctx.frames + np.arange(n), "task_index": np.full(n, task_index)}
    for name in PLACED:
        field = ctx.schema.field(name)
        table = table.set_column(table.schema.get_field_index(name), field, pa.array(placed[name], type=field.type))
    chunk, file = ctx.data.write(table)
    for c, track in ctx.tracks.items():
        track.begin()
        for rgb in ep.frames[c]:
            track.add(rgb)
    stats = {k: F.numeric_stats(np.asarray(table.column(k).to_pylist(), dtype=np.float64))
             for k, v in ctx.features.items() if v["dtype"] in F.NUMERIC}
    for c, (s, sq, lo, hi) in ep.img.items():
        stats[F.image_key(c)] = F.image_stats(s, sq, lo, hi, n * ctx.layout.cameras[c][0] * ctx.layout.cameras[c][1])
    ctx.stats.append(stats)
    ctx.episodes.append({"episode_index": index, "tasks": [ep.text], "length": n,
                         "data/chunk_index": chunk, "data/file_index": file,
                         "dataset_from_index": ctx.frames, "dataset_to_index": ctx.frames + n,
                         "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                         **{k: v for t in ctx.tracks.values() for k, v in t.end().items()},
                         **{f"stats/{k}/{s}": np.asarray(v).tolist() for k, d in stats.items() for s, v in d.items()}})
    ctx.ghost.write(json.dumps({"episode_index": index, **ep.ghost}) + "\n")
    ctx.frames += n
    return n


def _add_frames(step: Any, img: dict[str, list[np.ndarray]], frames: dict[str, list[np.ndarray]]) -> None:
    """A step's colour frames: into the per-channel stats (sum, sum of squares, min, max) and the mp4 frames."""
    for c, acc in img.items():
        px = step.color[c].reshape(-1, 3).astype(np.float64) / 255.0
        acc[0] += px.sum(0)
        acc[1] += (px**2).sum(0)
        acc[2] = np.minimum(acc[2], px.min(0))
        acc[3] = np.maximum(acc[3], px.max(0))
        if c in frames:
            frames[c].append(step.color[c])


@dataclass
class _Ctx:
    root: Path
    layout: F.Layout
    fps: float
    features: dict[str, dict[str, Any]]
    schema: Any
    data: _DataFiles
    ghost: Any
    tasks: dict[str, int]
    episodes: list[dict[str, Any]]
    stats: list[dict[str, Any]]
    tracks: dict[str, Mp4Track]     # camera -> its mp4 files (empty for --video images)
    frames: int = 0


def _finish(ctx: _Ctx, split: Any, part: str, robot_type: str) -> None:
    import pandas as pd

    from ghost_logs.version import SOFTWARE_VERSION

    root = ctx.root
    tasks = pd.DataFrame({"task_index": list(ctx.tasks.values())}, index=pd.Index(list(ctx.tasks), name="task"))
    tasks.to_parquet(root / L.TASKS)
    (root / L.EPISODES).parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(ctx.episodes).to_parquet(root / L.EPISODES, index=False)
    stats = {k: F.aggregate([s[k] for s in ctx.stats]) for k in ctx.stats[0]}
    (root / L.STATS).write_text(json.dumps(F.jsonable(stats), indent=1), encoding="utf-8")
    n = len(ctx.episodes)
    first_cams = json.loads((root / L.GHOST_EPISODES).read_text(encoding="utf-8").split("\n", 1)[0])["cameras"]
    info = {
        "codebase_version": L.CODEBASE_VERSION, "robot_type": robot_type, "total_episodes": n,
        "total_frames": ctx.frames, "total_tasks": len(ctx.tasks), "chunks_size": L.CHUNKS_SIZE,
        "data_files_size_in_mb": L.DATA_FILES_SIZE_MB, "video_files_size_in_mb": VIDEO_FILES_SIZE_MB, "fps": ctx.fps,
        "splits": {"train": f"0:{n}"}, "data_path": L.DATA_PATH,
        "video_path": L.VIDEO_PATH if ctx.tracks else None, "features": ctx.features,
        "ghost": {"format": L.GHOST_FORMAT, "software_version": SOFTWARE_VERSION, "split": split.name,
                  "part": part, "manifest_sha256": split.manifest_sha256, "state": ctx.layout.state_kind,
                  "cameras": first_cams, "episodes": L.GHOST_EPISODES,
                  "depth": "observation.depth.<camera>: 16-bit PNG, millimetres, 0 = no return",
                  "video": video_note(ctx.layout)},
    }
    (root / L.INFO).write_text(json.dumps(info, indent=1), encoding="utf-8")


def video_note(layout: F.Layout) -> str:
    if layout.video == "images":
        return "images: PNG frames in the rows, exact"
    c = CODECS[layout.video]
    return f"{layout.video}: {c.encoder} crf {c.crf}, {c.pix_fmt}, a key frame every {GOP} frames"


def export_lerobot(
    workspace: str | os.PathLike[str] | Workspace, split_name: str, out: str | os.PathLike[str], *,
    part: str = "train", video: str = DEFAULT_VIDEO, cameras: Sequence[str] | None = None, depth: bool = True,
    progress: bool = True, workers: int = 1, executor: ExecutorSpec | None = None,
) -> ExportResult:
    """Write split ``split_name`` (its ``part``) as a LeRobot v3.0 dataset at ``out`` (must not exist);
    ``depth=False`` leaves the depth frames out. Episodes are read by ``workers`` processes, or by
    Ray tasks with ``executor`` ray; this process alone writes the dataset, in split order."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise L.ExportError(f"--workers must be a positive integer, got {workers!r}")
    if video not in VIDEO_CHOICES:
        raise L.ExportError(f"--video {video!r} is not one of {', '.join(VIDEO_CHOICES)}")
    if video != "images":
        require_av(f"--video {video}", L.ExportError)
    if storage.is_url(out):  # written in a local staging folder, then uploaded file by file
        return _export_to_url(str(storage.location(out)), lambda local: export_lerobot(
            workspace, split_name, local, part=part, video=video, cameras=cameras, depth=depth, progress=progress,
            workers=workers, executor=executor))
    out = Path(out)
    if out.exists():
        raise L.ExportError(f"{out}: already exists; give a new folder (the export never writes into an old one)")
    if not out.parent.is_dir():
        raise L.ExportError(f"{out.parent}: no such folder to write the dataset into")
    ws = Workspace.of(workspace)
    split, entries = _entries(ws, split_name, part)
    layout, fps = _layout(ws.resolve(entries[0]["path"]), cameras)
    layout = replace(layout, video=video, fps=fps, depth=layout.depth if depth else ())
    _check_video_sizes(layout)
    tmp = out.parent / f".{out.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.partial"
    (tmp / L.GHOST_DIR).mkdir(parents=True)
    features = layout.features()
    schema = F.arrow_schema(features)
    try:
        with open(tmp / L.GHOST_EPISODES, "w", encoding="utf-8") as ghost:
            tracks = {} if video == "images" else {
                c: Mp4Track(tmp, F.image_key(c), L.VIDEO_PATH, video, fps, hw) for c, hw in layout.cameras.items()}
            ctx = _Ctx(tmp, layout, fps, features, schema, _DataFiles(tmp, schema), ghost, {}, [], [], tracks)
            try:
                _write_all(ctx, ws, entries, (workers, executor), f"export {split_name}" if progress else None)
            finally:
                ctx.data.close()
                for t in tracks.values():
                    t.close()
        _finish(ctx, split, part, _robot_type(entries))
        os.rename(tmp, out)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, GhostError | KeyboardInterrupt):
            raise
        if isinstance(exc, OSError):
            raise L.ExportError(f"{out}: writing the dataset failed ({exc.strerror or exc}); nothing was kept") from None
        raise
    return ExportResult(out, len(entries), ctx.frames)


def _export_to_url(url: str, export: Any) -> ExportResult:
    """``export`` into a local staging folder, then every file uploaded under ``url`` (which must
    hold nothing yet), ``meta/info.json`` — what makes it a dataset — last. A failed upload takes
    back what it put up and keeps the staging folder (named in the error); otherwise it is removed."""
    if storage.list_files(url, ""):
        raise L.ExportError(f"{url}: already holds objects; give a new prefix (the export never writes into an old one)")
    staging = Path(tempfile.mkdtemp(prefix="ghost-lerobot-"))
    keep = False
    try:
        r = export(staging / storage.name_of(url))
        try:
            storage.publish_tree(Path(r.out), url, last="meta/info.json")
        except StorageError as exc:
            keep = True
            raise L.ExportError(f"{exc}; the exported dataset is kept at {r.out} (delete it when done)") from None
    finally:
        if not keep:
            shutil.rmtree(staging, ignore_errors=True)
    return replace(r, out=url)


def _write_all(ctx: _Ctx, ws: Workspace, entries: list[dict[str, Any]],
               where: tuple[int, ExecutorSpec | None], bar: str | None) -> None:
    """Read the episodes where ``where`` (workers, executor) says, write them here in split order;
    at most two per worker read ahead (memory: one episode's rows and frames each)."""
    from tqdm import tqdm

    workers, executor = where
    on_ray = executor is not None and executor.kind == "ray"
    tasks = [Task(e["path"], read_episode, (ws.resolve(e["path"]).absolute() if on_ray else ws.resolve(e["path"]),
                                            e, ctx.layout, ctx.fps)) for e in entries]
    with open_executor(executor, workers) as ex, \
            tqdm(total=len(tasks), desc=bar, unit="episode", disable=None if bar else True) as progress:
        for i, ep in ex.run(tasks, window=2 * ex.slots, ordered=True):
            _write_episode(ctx, ep, i)
            progress.update()


def _check_video_sizes(layout: F.Layout) -> None:
    if layout.video == "images":
        return
    pix = CODECS[layout.video].pix_fmt
    odd = [f"{c} {w}x{h}" for c, (h, w) in layout.cameras.items() if pix == "yuv420p" and (h % 2 or w % 2)]
    if odd:
        raise L.ExportError(f"--video {layout.video} stores {pix}, which needs even frame sizes, but camera(s) "
                            f"{', '.join(odd)} are not; use --video h264 or --video images")


def _robot_type(entries: list[dict[str, Any]]) -> str:
    kinds = sorted({e["embodiment"] for e in entries})
    return kinds[0] if len(kinds) == 1 else "+".join(kinds)
