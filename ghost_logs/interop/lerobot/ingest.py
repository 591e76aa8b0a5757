"""``ghost ingest lerobot``: a LeRobot v3.0 dataset as episodes.

The whole dataset is checked before the first episode is written (info.json, tasks, episode rows,
every data file's schema and row counts, the mp4 files' heads); episodes are then written through
:class:`~ghost_logs.ingest.common.OutputBatch`, one episode's rows in memory at a time, so a
failure half-way leaves nothing in the workspace.

A dataset exported by ``ghost export lerobot`` comes back whole from its ``meta/ghost/`` (record,
calibration, keypoints, sub-goals, outcomes, goal predictions). Any other dataset needs the
cameras' calibration (``--calibration``) and, for keypoints, the arm model (``--fk vx300s``, with an
ALOHA 14-joint state): sub-goals then come from the gripper as for ALOHA HDF5 files.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ghost_logs.interop.lerobot import features as F
from ghost_logs.interop.lerobot import layout as L
from ghost_logs.interop.lerobot.video import check_mp4, probe_mp4, read_frames, require_av
from ghost_logs.log.records import (
    CameraSpec,
    EpisodeInfo,
    EpisodeOutcome,
    GoalPrediction,
    JointState,
    StepOutcome,
    SubGoal,
)
from ghost_logs.workspace import Workspace

Err = L.LeRobotFormatError


@dataclass
class _Episode:
    index: int
    length: int
    file: Path
    task: str
    ghost: dict[str, Any] | None = None
    videos: dict[str, tuple[Path, float]] = field(default_factory=dict)  # camera -> (mp4, from_timestamp s)


@dataclass
class _Dataset:
    root: Path
    info: dict[str, Any]
    episodes: list[_Episode]
    cameras: list[str]               # colour cameras: PNG/JPEG in the rows or mp4 (``video``)
    depth: list[str]
    video: list[str]                 # those of ``cameras`` whose frames are mp4
    specs: dict[str, CameraSpec] = field(default_factory=dict)


def _read_parquet(path: Path, what: str, columns: list[str] | None = None) -> Any:
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not path.is_file():
        raise Err(f"{path}: missing ({what}); re-download or re-export the dataset")
    try:
        return pq.read_table(path, columns=columns)
    except (pa.ArrowException, OSError) as exc:
        raise Err(f"{path}: not a readable Parquet file ({type(exc).__name__}: {exc}); re-download or re-export "
                  "the dataset") from None


def _data_schema(path: Path) -> Any:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return pq.ParquetFile(path).schema_arrow
    except (pa.ArrowException, OSError) as exc:
        raise Err(f"{path}: not a readable Parquet file ({type(exc).__name__}: {exc}); re-download or re-export "
                  "the dataset") from None


def _ghost_lines(root: Path) -> dict[int, dict[str, Any]]:
    path = root / L.GHOST_EPISODES
    if not path.is_file():
        return {}
    out = {}
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        try:
            d = json.loads(line)
            out[int(d["episode_index"])] = d
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            raise Err(f"{path}: line {n} is not a valid episode line; re-export the dataset") from None
    return out


def inspect_dataset(root: Path) -> _Dataset:
    """Everything checked that can be checked without decoding frames; raises one-line errors."""
    info = L.read_info(root)
    feats = info["features"]
    tasks_t = _read_parquet(root / L.TASKS, "task list")
    tasks = dict(zip(tasks_t.column("task_index").to_pylist(),
                     tasks_t.column("task").to_pylist() if "task" in tasks_t.column_names
                     else tasks_t.column("__index_level_0__").to_pylist(), strict=True))
    ep_files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not ep_files:
        raise Err(f"{root / 'meta' / 'episodes'}: no episode rows (chunk-*/file-*.parquet); re-download the dataset")
    ghost = _ghost_lines(root)
    episodes: list[_Episode] = []
    for p in ep_files:
        t = _read_parquet(p, "episode rows")
        need = ["episode_index", "length", "data/chunk_index", "data/file_index"]
        if any(c not in t.column_names for c in need):
            raise Err(f"{p}: lacks column(s) {', '.join(c for c in need if c not in t.column_names)}; re-download the "
                      "dataset")
        for r in t.select([*need, *(["tasks"] if "tasks" in t.column_names else [])]).to_pylist():
            file = root / info.get("data_path", L.DATA_PATH).format(chunk_index=r["data/chunk_index"],
                                                                   file_index=r["data/file_index"])
            task = (r.get("tasks") or [""])[0]
            episodes.append(_Episode(int(r["episode_index"]), int(r["length"]), file, task,
                                     ghost.get(int(r["episode_index"]))))
    _check_data(root, info, episodes)
    videos = [k for k, v in feats.items() if v["dtype"] == "video"]
    if videos:
        require_av(f"{root}: its frames are mp4 video ({', '.join(videos)}); importing them", Err)
        _check_videos(root, info, ep_files, videos, {e.index: e for e in episodes})
    cams = [k[len("observation.images."):] for k, v in feats.items()
            if k.startswith("observation.images.") and v["dtype"] in ("image", "video")]
    depth = [k[len("observation.depth."):] for k, v in feats.items()
             if k.startswith("observation.depth.") and v["dtype"] == "image"]
    video = [c for c in cams if feats[F.image_key(c)]["dtype"] == "video"]
    del tasks
    return _Dataset(root, info, sorted(episodes, key=lambda e: e.index), cams, depth, video)


def _check_data(root: Path, info: dict[str, Any], episodes: list[_Episode]) -> None:
    """Every data file readable, holding every feature, with each episode's stated number of rows."""
    want = [k for k, v in info["features"].items() if v["dtype"] != "video"]
    by_file: dict[Path, list[_Episode]] = {}
    for e in episodes:
        by_file.setdefault(e.file, []).append(e)
    for path, eps in by_file.items():
        if not path.is_file():
            raise Err(f"{path}: missing data file (episode {eps[0].index} is in it); re-download the dataset")
        names = set(_data_schema(path).names)
        lacking = [k for k in want if k not in names]
        if lacking:
            raise Err(f"{path}: lacks feature(s) {', '.join(lacking)} that meta/info.json declares; the file does not "
                      "belong to this dataset — re-download or re-export it")
        counts = np.bincount(np.asarray(_read_parquet(path, "data", ["episode_index"]).column(0).to_numpy(),
                                        dtype=np.int64), minlength=max(e.index for e in eps) + 1)
        for e in eps:
            if counts[e.index] != e.length:
                raise Err(f"{path}: episode {e.index} has {counts[e.index]} rows, meta/episodes says {e.length}; the "
                          "dataset is inconsistent — re-download or re-export it")


def _check_videos(root: Path, info: dict[str, Any], ep_files: list[Path], videos: list[str],
                  episodes: dict[int, _Episode]) -> None:
    """Every episode's mp4 of every video feature named, present and opening as a video; notes where it starts."""
    template = info.get("video_path") or L.VIDEO_PATH
    for p in ep_files:
        t = _read_parquet(p, "episode rows")
        for key in videos:
            cols = [f"videos/{key}/chunk_index", f"videos/{key}/file_index", f"videos/{key}/from_timestamp"]
            if any(c not in t.column_names for c in cols):
                raise Err(f"{p}: lacks {', '.join(c for c in cols if c not in t.column_names)} for video feature "
                          f"{key}; re-download the dataset")
            seen: set[Path] = set()
            for i, chunk, file, start in zip(*(t.column(c).to_pylist() for c in ["episode_index", *cols]), strict=True):
                mp4 = root / template.format(video_key=key, chunk_index=chunk, file_index=file)
                if mp4 not in seen:
                    check_mp4(mp4, Err)
                    probe_mp4(mp4, Err)
                    seen.add(mp4)
                episodes[int(i)].videos[key[len("observation.images."):]] = (mp4, float(start))


# --------------------------------------------------------------------------- per step
def _image(cell: dict[str, Any] | None, root: Path, what: str, *, depth: bool) -> np.ndarray:
    import cv2

    from ghost_logs.ingest.common import to_rgb8

    data = None if cell is None else cell.get("bytes")
    if data is None and cell is not None and cell.get("path"):
        data = (root / cell["path"]).read_bytes()
    if data is None:
        raise Err(f"{what}: no image bytes; re-download or re-export the dataset")
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise Err(f"{what}: not a decodable PNG/JPEG frame (damaged); re-download or re-export the dataset")
    if depth:
        if img.dtype != np.uint16 or img.ndim != 2:
            raise Err(f"{what}: depth frames must be 16-bit single-channel PNG (mm), got {img.dtype} {img.shape}")
        return img
    return to_rgb8(img, "bgr", what)


def _rows(ds: _Dataset, ep: _Episode) -> list[dict[str, Any]]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        t = pq.read_table(ep.file, filters=[("episode_index", "=", ep.index)])
    except (pa.ArrowException, OSError) as exc:
        raise Err(f"{ep.file}: episode {ep.index} could not be read ({type(exc).__name__}: {exc}); re-download or "
                  "re-export the dataset") from None
    return sorted(t.to_pylist(), key=lambda r: r["frame_index"])


def _video_frames(ds: _Dataset, ep: _Episode) -> dict[str, Iterator[np.ndarray]]:
    """Per mp4 camera, the episode's frames in order, decoded one at a time as the rows are written."""
    fps = float(ds.info["fps"])
    return {c: read_frames(*ep.videos[c], ep.length, fps, Err, f"episode {ep.index}") for c in ds.video}


def _frames(ds: _Dataset, row: dict[str, Any], ep: _Episode, video: dict[str, Iterator[np.ndarray]]
            ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    where = f"{ep.file}: episode {ep.index} frame {row['frame_index']}"
    color = {c: next(video[c]) if c in video else
             _image(row[F.image_key(c)], ds.root, f"{where} {F.image_key(c)}", depth=False) for c in ds.cameras}
    depth = {c: _image(row[F.depth_key(c)], ds.root, f"{where} {F.depth_key(c)}", depth=True) for c in ds.depth}
    return color, depth


# --------------------------------------------------------------------------- ours (meta/ghost)
def _info_from_record(rec: dict[str, Any]) -> tuple[EpisodeInfo, EpisodeOutcome]:
    from dataclasses import fields

    info = EpisodeInfo(**{f.name: rec[f.name] for f in fields(EpisodeInfo) if f.name in rec})
    outcome = EpisodeOutcome(**{f.name: rec[f.name] for f in fields(EpisodeOutcome) if f.name in rec})
    return info, outcome


def _write_ours(ds: _Dataset, ep: _Episode, path: Path, progress: bool) -> None:
    from tqdm import tqdm

    from ghost_logs.log.writer import EpisodeWriter

    g = ep.ghost
    info, outcome = _info_from_record(g["record"])
    state_names = ds.info["features"][F.STATE]["names"]
    joints = ds.info.get("ghost", {}).get("state") == "joints"
    cams = [ds.specs[c] for c in ds.specs]
    video = _video_frames(ds, ep)
    with EpisodeWriter(path, info, cameras=cams, start_time_ns=int(g["record"]["start_time_ns"])) as w:
        for row in tqdm(_rows(ds, ep), desc=f"write episode {ep.index}", unit="step", leave=False,
                        disable=None if progress else True):
            color, depth = _frames(ds, row, ep, video)
            action = np.asarray(row[F.ACTION], dtype=np.float64)
            ee = np.asarray(row[F.EE_POSE], dtype=np.float64)
            w.write_step(
                keypoints=np.asarray(row[F.KEYPOINTS]), gripper_opening_m=float(row[F.GRIPPER_OPENING]),
                gripper_closed=bool(row[F.GRIPPER_CLOSED]), keypoint_source=g["keypoint_source"] or "fk",
                keypoint_confidence=np.asarray(row[F.KEYPOINT_CONFIDENCE]), color=color, depth_mm=depth,
                joints=JointState(list(state_names), np.asarray(row[F.STATE], dtype=np.float64)) if joints else None,
                action=None if np.isnan(action).any() else action, ee_pose=None if np.isnan(ee).any() else ee,
                log_time_ns=int(row[F.LOG_TIME]),
            )
        for sg in g["subgoals"]:
            w.write_subgoal(SubGoal(**sg))
        for o in g["outcomes"]:
            w.write_outcome(StepOutcome(**o))
        for p in g["goal_predictions"]:
            w.write_goal_prediction(GoalPrediction(**{k: np.asarray(v) if k in ("weights", "means", "sampled")
                                                      or (k == "target" and v is not None) else v
                                                      for k, v in p.items()}))
        start = int(g["record"]["start_time_ns"])
        for t, text in g["language"]:
            if not (t == start and text == info.instruction):  # the writer logs the instruction at open itself
                w.write_language(text, t)
        w.finish(outcome)


# --------------------------------------------------------------------------- theirs (--fk)
def _write_foreign(ds: _Dataset, ep: _Episode, path: Path, settings: Any, progress: bool) -> None:
    from tqdm import tqdm

    from ghost_logs.ingest.aloha_hdf5 import ALOHA_JOINT_NAMES, ARM_INDEX, GRIPPER_INDEX
    from ghost_logs.ingest.common import action_from_pose, episode_id_for, gripper_subgoals, safe_name
    from ghost_logs.log.writer import EpisodeWriter
    from ghost_logs.robots import arm_fk
    from ghost_logs.robots.fk import VX300S_JOINTS

    rows = _rows(ds, ep)
    state = np.asarray([r[F.STATE] for r in rows], dtype=np.float64)
    if state.ndim != 2 or state.shape[1] != len(ALOHA_JOINT_NAMES):
        raise Err(f"{ds.root}: --fk {settings.fk} needs the 14-joint ALOHA state (left arm 6 + gripper, right arm "
                  f"6 + gripper), but observation.state has shape {state.shape[1:]}")
    a = 7 * ARM_INDEX[settings.arm]
    poses = arm_fk(settings.fk, settings.T_world_base)(state[:, a: a + len(VX300S_JOINTS)])
    opening = settings.opening_m(state[:, GRIPPER_INDEX[settings.arm]])
    kps, ees = zip(*(settings.gripper.keypoints(poses[i], float(opening[i])) for i in range(len(rows))), strict=True)
    keypoints, ee = np.stack(kps), np.stack(ees)
    act = np.asarray([r[F.ACTION] for r in rows], dtype=np.float64)
    # the leader's gripper command, when the action is ALOHA's 14 joint targets: the follower stops on the object
    signal = settings.opening_m(act[:, GRIPPER_INDEX[settings.arm]]) if act.shape[1:] == (14,) else opening
    subgoals = gripper_subgoals(signal, keypoints, settings.closed_below_m, where=f"{ds.root} episode {ep.index}")
    names = ds.info["features"][F.STATE].get("names") or list(ALOHA_JOINT_NAMES)
    info = EpisodeInfo(kind="teleop", embodiment=str(ds.info.get("robot_type") or "lerobot"),
                       task=safe_name(ep.task.lower())[:64] or safe_name(ds.root.name), instruction=ep.task,
                       source="real", fps=float(ds.info["fps"]),
                       episode_id=episode_id_for("lerobot", ds.root.name, ds.info.get("total_frames"), ep.index),
                       extra={"ingested_from": str(ds.root), "ingest_format": "lerobot-v3.0",
                              "lerobot_episode_index": str(ep.index), "keypoints_from": f"fk {settings.fk}",
                              "subgoals": "gripper"})
    start = (ds.root / L.INFO).stat().st_mtime_ns  # LeRobot keeps no capture time; the dataset's date is the anchor
    n = len(rows)
    video = _video_frames(ds, ep)
    with EpisodeWriter(path, info, cameras=list(ds.specs.values()), start_time_ns=start) as w:
        for k, row in enumerate(tqdm(rows, desc=f"write episode {ep.index}", unit="step", leave=False,
                                     disable=None if progress else True)):
            color, depth = _frames(ds, row, ep, video)
            nxt = min(k + 1, n - 1)
            w.write_step(keypoints=keypoints[k], keypoint_source="fk", gripper_opening_m=float(opening[k]),
                         gripper_closed=bool(opening[k] < settings.closed_below_m), color=color, depth_mm=depth,
                         joints=JointState(list(names), state[k]), action=action_from_pose(ee[nxt], float(opening[nxt])),
                         ee_pose=ee[k], log_time_ns=start + round(float(row["timestamp"]) * 1e9))
        for sg in subgoals:
            w.write_subgoal(sg)
        w.finish(None)


# --------------------------------------------------------------------------- entry point
def _calibrate(ds: _Dataset, calibration: Path | None) -> None:
    from ghost_logs.ingest.common import camera_spec_from_dict, load_calibration

    given = load_calibration(calibration) if calibration else {}
    ours = ds.info.get("ghost", {}).get("cameras", {})
    for c in ds.cameras:
        if c in given:
            ds.specs[c] = camera_spec_from_dict(c, given[c], f"calibration {calibration}")
        elif c in ours:
            # our frames come decoded and lossless: stored again as PNG they stay the same pixels
            ds.specs[c] = camera_spec_from_dict(c, {**ours[c], "color_format": "png"},
                                                f"{ds.root / L.INFO} ghost.cameras")
        else:
            raise Err(f"{ds.root}: camera {c!r} has no calibration (LeRobot datasets carry none); give --calibration "
                      "cams.yaml with cameras: {" + c + ": {K, D, width, height, T_world_optical}}")
        ds.specs[c].has_depth = c in ds.depth


def _settings(calibration: Path | None, fk: str | None) -> Any:
    from ghost_logs.ingest.aloha_hdf5 import AlohaSettings
    from ghost_logs.ingest.aloha_hdf5 import _settings as parse
    from ghost_logs.ingest.common import load_structured, require_mapping

    top = require_mapping(load_structured(calibration, "calibration"), f"calibration {calibration}") if calibration else {}
    s = parse(require_mapping(top.get("aloha"), f"calibration {calibration}: aloha"),
              f"calibration {calibration}: aloha") if top.get("aloha") else AlohaSettings()
    if fk:
        s.fk = fk
    return s


def ingest_lerobot(
    root: str | os.PathLike[str], workspace: str | os.PathLike[str] | Workspace, *,
    calibration: str | os.PathLike[str] | None = None, fk: str | None = None, name: str | None = None,
    overwrite: bool = False, progress: bool = True,
) -> list[Path]:
    """Import every episode of the LeRobot v3.0 dataset at ``root`` into ``<workspace>/episodes/``."""
    from tqdm import tqdm

    from ghost_logs.ingest.common import OutputBatch, safe_name
    from ghost_logs.robots.fk import ARM_MODELS

    root = Path(root)
    calib = Path(calibration) if calibration else None
    if fk is not None and fk not in ARM_MODELS:
        raise Err(f"--fk {fk!r} is not a known arm model ({', '.join(ARM_MODELS)})")
    ds = inspect_dataset(root)
    _calibrate(ds, calib)
    ours = all(e.ghost is not None for e in ds.episodes) and F.KEYPOINTS in ds.info["features"]
    settings = None if ours else _settings(calib, fk)
    if not ours and not settings.fk:
        raise Err(f"{root}: the dataset has no keypoints (observation.keypoints) and no arm model was given; for an "
                  "ALOHA dataset (14 joint positions) give --fk vx300s (and the arm's base in --calibration aloha: "
                  "T_world_base)")
    stem = safe_name(name or root.name)
    names = [f"{stem}_{e.index:03d}" if name or not ours else Path(e.ghost["source_path"]).stem for e in ds.episodes]
    batch = OutputBatch.for_workspace(workspace, overwrite=overwrite)
    batch.check_free(names)
    with batch:
        for ep, n in zip(tqdm(ds.episodes, desc=f"ingest {root.name}", unit="episode",
                              disable=None if progress else True), names, strict=True):
            if ours:
                _write_ours(ds, ep, batch.reserve(n), progress)
            else:
                _write_foreign(ds, ep, batch.reserve(n), settings, progress)
    return list(batch.written)
