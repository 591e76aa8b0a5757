"""``ghost ingest human-video``: a folder of RGB-D frames + hand tracks + annotations -> a ``human`` episode.

Folder layout (see ``docs/ingest.md``)::

    demo/
      calibration.yaml     cameras: {name: {K, D, width, height, T_world_optical}}   (or .json)
      color/000000.png     one camera: frames directly here; several: color/<cam>/000000.png (png or jpg)
      depth/000000.png     optional; 16-bit PNG, millimetres, registered to colour; same layout
      keypoints.npz        keypoints (T, 4, 3) m, confidence (T, 4), frame "world" or a camera name,
                           optional closed (T,) bool     (or keypoints.json with the same keys)
      subgoals.yaml        [{step: 41, label: grasp}, ...]  step = frame index   (or .json)
      meta.yaml            optional: task, instruction, fps (of the frames), operator, objects, variant,
                           start_time_ns, outcome: {success, steps_completed, steps_total, score, failure_reason}
      timestamps.txt       optional: capture time of each frame, integer ns, one per line

Keypoints are palm, thumb tip, index tip, grasp centre (``records.HUMAN_KEYPOINT_NAMES``). Frames
where the tracker lost the hand (NaN keypoints) keep the last seen keypoints with confidence 0,
so the step clock stays regular and a consumer can weigh or skip them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from ghost_logs.errors import IngestError
from ghost_logs.ingest.common import (
    OutputBatch,
    camera_spec_from_dict,
    check_keys,
    episode_id_for,
    load_calibration,
    load_structured,
    nearest_previous,
    read_image_file,
    require_mapping,
    safe_name,
    source_fingerprint,
    step_times,
)
from ghost_logs.log.records import CameraSpec, EpisodeInfo, EpisodeOutcome, SubGoal
from ghost_logs.metadata import parse_outcome

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def _first(folder: Path, stem: str, suffixes: tuple[str, ...]) -> Path | None:
    for s in suffixes:
        if (folder / f"{stem}{s}").is_file():
            return folder / f"{stem}{s}"
    return None


def _frames(folder: Path, what: str) -> list[Path]:
    """Image files of a frame folder in frame order (numeric stems: 000000.png, 1.png, ...)."""
    files = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()]
    try:
        files.sort(key=lambda p: int(p.stem))
    except ValueError:
        raise IngestError(f"{what} {folder}: frame files must be named by frame number (000000.png, ...)") from None
    if not files:
        raise IngestError(f"{what} {folder}: no .png/.jpg frames")
    idx = [int(p.stem) for p in files]
    if idx != list(range(idx[0], idx[0] + len(idx))):
        gaps = sorted(set(range(idx[0], idx[-1] + 1)) - set(idx))[:5]
        raise IngestError(f"{what} {folder}: frame numbers are not consecutive (missing e.g. {gaps})")
    return files


@dataclass
class _Demo:
    folder: Path
    cameras: list[CameraSpec]
    color: dict[str, list[Path]]
    depth: dict[str, list[Path]]
    keypoints: np.ndarray      # (T, 4, 3) world
    confidence: np.ndarray     # (T, 4)
    closed: np.ndarray | None  # (T,)
    subgoals: list[tuple[int, str]]
    meta: dict[str, Any]
    keypoint_frame: str
    timestamps_ns: np.ndarray | None  # (T,) capture times, from timestamps.txt


def _load_keypoints(path: Path) -> dict[str, Any]:
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except (OSError, ValueError) as exc:
            raise IngestError(f"keypoints {path}: not a readable .npz ({exc})") from None
    return require_mapping(load_structured(path, "keypoints"), f"keypoints {path}")


def _meta(folder: Path) -> dict[str, Any]:
    meta_path = _first(folder, "meta", (".yaml", ".yml", ".json"))
    meta = require_mapping(load_structured(meta_path, "meta") if meta_path else {}, f"meta {meta_path}")
    check_keys(meta, {"task", "instruction", "fps", "operator", "objects", "variant", "start_time_ns", "outcome"},
               f"meta {meta_path}")
    if "outcome" in meta:  # checked here, before anything is written
        meta["outcome"] = parse_outcome(meta["outcome"], f"meta {meta_path}: outcome", IngestError)
    return meta


def _cameras(folder: Path, calibration: Path | None) -> tuple[list[CameraSpec], dict[str, list[Path]], dict[str, list[Path]]]:
    """Calibrated cameras and their colour and depth frame files, checked against the calibration."""
    calib_path = calibration or _first(folder, "calibration", (".yaml", ".yml", ".json"))
    if calib_path is None:
        raise IngestError(f"human video {folder}: no calibration.yaml/.json (cameras with K, D, width, height, "
                          "T_world_optical); pass one with --calibration")
    calib = load_calibration(calib_path)

    color_root, depth_root = folder / "color", folder / "depth"
    if not color_root.is_dir():
        raise IngestError(f"human video {folder}: no color/ folder of frames")
    subdirs = sorted(p.name for p in color_root.iterdir() if p.is_dir())
    if subdirs:
        cam_names = subdirs
    elif len(calib) == 1:
        cam_names = list(calib)
    else:
        raise IngestError(f"human video {folder}: color/ holds frames directly but the calibration has "
                          f"{len(calib)} cameras {sorted(calib)}; put each camera's frames in color/<cam>/")
    cameras, color, depth = [], {}, {}
    for cam in cam_names:
        cdir = color_root / cam if subdirs else color_root
        ddir = depth_root / cam if subdirs else depth_root
        if cam not in calib:
            raise IngestError(f"human video {folder}: camera {cam!r} (color/{cam}/) has no calibration in "
                              f"{calib_path} (calibrated: {sorted(calib)})")
        color[cam] = _frames(cdir, f"camera {cam!r} colour")
        if ddir.is_dir() and any(p.suffix.lower() == ".png" for p in ddir.iterdir()):
            depth[cam] = _frames(ddir, f"camera {cam!r} depth")
            if len(depth[cam]) != len(color[cam]):
                raise IngestError(f"human video {folder}: camera {cam!r} has {len(color[cam])} colour frames but "
                                  f"{len(depth[cam])} depth frames")
        fmt = "jpeg" if color[cam][0].suffix.lower() in (".jpg", ".jpeg") else "png"
        spec = camera_spec_from_dict(cam, {"color_format": fmt, **calib[cam], "has_depth": cam in depth},
                                     f"calibration {calib_path}")
        if not spec.fixed:
            raise IngestError(f"human video {folder}: camera {cam!r} is mounted on the gripper (parent_frame: ee), "
                              "but a human demo has no gripper pose; calibrate it in world (T_world_optical)")
        rgb = read_image_file(color[cam][0], f"camera {cam!r} colour", depth=False)
        if rgb.shape[:2] != (spec.height, spec.width):
            raise IngestError(f"human video {folder}: camera {cam!r} frames are {rgb.shape[1]}x{rgb.shape[0]}, the "
                              f"calibration says {spec.width}x{spec.height}")
        if cam in depth:
            d = read_image_file(depth[cam][0], f"camera {cam!r} depth", depth=True)
            if d.shape != (spec.height, spec.width):
                raise IngestError(f"human video {folder}: camera {cam!r} depth is {d.shape[1]}x{d.shape[0]}, colour "
                                  f"{spec.width}x{spec.height}; register depth to colour first")
        cameras.append(spec)
    counts = {c: len(v) for c, v in color.items()}
    if len(set(counts.values())) != 1:
        raise IngestError(f"human video {folder}: cameras have different frame counts {counts}")
    return cameras, color, depth


def _keypoints(folder: Path, keypoints: Path | None, cameras: list[CameraSpec], T: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, str]:
    """(keypoints (T, 4, 3) world, confidence (T, 4), closed (T,) or None, the file's frame)."""
    kp_path = keypoints or _first(folder, "keypoints", (".npz", ".json", ".yaml"))
    if kp_path is None:
        raise IngestError(f"human video {folder}: no keypoints.npz/.json with per-frame hand keypoints (T, 4, 3) m")
    kd = _load_keypoints(kp_path)
    if "keypoints" not in kd:
        raise IngestError(f"keypoints {kp_path}: no 'keypoints' array of shape (T, 4, 3)")
    try:
        kp = np.asarray(kd["keypoints"], dtype=np.float64)
        conf = np.asarray(kd["confidence"], dtype=np.float64) if "confidence" in kd else np.ones(kp.shape[:2])
    except (TypeError, ValueError):
        raise IngestError(f"keypoints {kp_path}: keypoints/confidence must be numeric arrays") from None
    if kp.ndim != 3 or kp.shape[1:] != (4, 3):
        raise IngestError(f"keypoints {kp_path}: keypoints have shape {kp.shape}; expected (T, 4, 3) metres")
    if len(kp) != T:
        raise IngestError(f"keypoints {kp_path}: {len(kp)} keypoint frames but {T} video frames in {folder}; "
                          "the tracker output must have one entry per frame")
    if conf.shape != (T, 4):
        raise IngestError(f"keypoints {kp_path}: confidence has shape {conf.shape}; expected ({T}, 4)")
    closed = None
    if "closed" in kd:
        closed = np.asarray(kd["closed"]).astype(bool).reshape(-1)
        if closed.shape != (T,):
            raise IngestError(f"keypoints {kp_path}: closed has {closed.size} values; expected {T}")
    frame = str(np.asarray(kd.get("frame", "world")))
    if frame != "world":
        spec = next((c for c in cameras if c.name == frame), None)
        if spec is None:
            raise IngestError(f"keypoints {kp_path}: frame {frame!r} is neither 'world' nor a camera "
                              f"({[c.name for c in cameras]})")
        kp = kp @ spec.T_world_optical[:3, :3].T + spec.T_world_optical[:3, 3]  # optical -> world
    lost = ~np.all(np.isfinite(kp), axis=(1, 2))
    if lost.all():
        raise IngestError(f"keypoints {kp_path}: the hand is never tracked (all keypoints NaN)")
    if lost.any():
        # hold the last seen pose (the first seen, before the hand appears) and mark it untrusted
        good = np.flatnonzero(~lost)
        src = nearest_previous(good, np.arange(T))
        src = np.where(src < 0, 0, src)
        kp = kp[good[src]]
        conf = conf.copy()
        conf[lost] = 0.0
    conf = np.clip(np.nan_to_num(conf, nan=0.0), 0.0, 1.0)
    return kp, conf, closed, frame


def _subgoal_marks(folder: Path, subgoals: Path | None, T: int) -> list[tuple[int, str]]:
    """``[(frame index, label), ...]`` from subgoals.yaml/.json, increasing, inside the video."""
    sg_path = subgoals or _first(folder, "subgoals", (".yaml", ".yml", ".json"))
    marks: list[tuple[int, str]] = []
    if sg_path is None:
        # Human demos get their sub-goals only from annotations; without them π_hi has nothing to learn.
        log.warning("human video %s: no subgoals.yaml/.json, so the episode has no sub-goals; annotate it "
                    "afterwards with `ghost annotate EPISODE --step N --label grasp`, or pass --subgoals", folder)
    else:
        raw = load_structured(sg_path, "sub-goals")
        if isinstance(raw, dict) and "subgoals" in raw:
            raw = raw["subgoals"]
        if not isinstance(raw, list):
            raise IngestError(f"sub-goals {sg_path}: expected a list of {{step, label}}")
        for i, item in enumerate(raw):
            item = require_mapping(item, f"sub-goals {sg_path}[{i}]")
            check_keys(item, {"step", "label"}, f"sub-goals {sg_path}[{i}]")
            try:
                step = int(item["step"])
            except (KeyError, TypeError, ValueError):
                raise IngestError(f"sub-goals {sg_path}[{i}]: 'step' (the frame index) must be an integer") from None
            if not 0 <= step < T:
                raise IngestError(f"sub-goals {sg_path}[{i}]: step {step} is outside the video's frames 0..{T - 1}")
            if marks and step <= marks[-1][0]:
                raise IngestError(f"sub-goals {sg_path}[{i}]: steps must increase ({marks[-1][0]} then {step})")
            marks.append((step, str(item.get("label", f"subgoal_{i}"))))
    return marks


def _timestamps(folder: Path, T: int) -> np.ndarray | None:
    """(T,) capture times in ns from timestamps.txt, when the folder has one."""
    stamps = None
    ts_path = folder / "timestamps.txt"
    if ts_path.is_file():
        try:
            stamps = np.array([int(x) for x in ts_path.read_text().split()], dtype=np.int64)
        except ValueError:
            raise IngestError(f"timestamps {ts_path}: expected one integer capture time (ns) per frame") from None
        if len(stamps) != T:
            raise IngestError(f"timestamps {ts_path}: {len(stamps)} times but {T} frames")
        if np.any(np.diff(stamps) <= 0):
            raise IngestError(f"timestamps {ts_path}: capture times must increase frame to frame")
    return stamps


def _inspect(folder: Path, calibration: Path | None, keypoints: Path | None, subgoals: Path | None) -> _Demo:
    """Open and check the whole folder (meta, cameras, keypoints, sub-goals, times) before writing."""
    if not folder.is_dir():
        raise IngestError(f"human video {folder}: not a folder")
    meta = _meta(folder)
    cameras, color, depth = _cameras(folder, calibration)
    T = len(next(iter(color.values())))
    kp, conf, closed, frame = _keypoints(folder, keypoints, cameras, T)
    return _Demo(folder, cameras, color, depth, kp, conf, closed, _subgoal_marks(folder, subgoals, T), meta, frame,
                 _timestamps(folder, T))


def _clock(demo: _Demo, fps: float | None, source_fps: float | None) -> tuple[float, float, np.ndarray, np.ndarray]:
    """(frame rate, output rate, output step times (ns from the first frame), frame index per step)."""
    meta, folder, T = demo.meta, demo.folder, len(demo.keypoints)
    try:
        src_fps = float(source_fps or meta.get("fps", 15.0))
        out_fps = float(fps or src_fps)
    except (TypeError, ValueError):
        raise IngestError(f"human video {folder}: fps must be a number") from None
    if src_fps <= 0 or out_fps <= 0:
        raise IngestError(f"human video {folder}: fps must be positive")
    if demo.timestamps_ns is not None:
        # real capture times: a recorder that dropped frames keeps the others where they were
        src_times = demo.timestamps_ns - demo.timestamps_ns[0]
        fps_from_meta = fps or meta.get("fps")
        out_fps = float(fps_from_meta) if fps_from_meta else (T - 1) * 1e9 / max(int(src_times[-1]), 1)
    else:
        src_times = np.round(np.arange(T) * 1e9 / src_fps).astype(np.int64)
    times = step_times(0, int(src_times[-1]), out_fps)
    return src_fps, out_fps, times, nearest_previous(src_times, times)


def _start_ns(demo: _Demo) -> int:
    if demo.timestamps_ns is not None:
        return int(demo.timestamps_ns[0])
    if "start_time_ns" in demo.meta:
        return int(demo.meta["start_time_ns"])
    # no capture time anywhere: the first frame's file time is the best anchor left
    return demo.color[demo.cameras[0].name][0].stat().st_mtime_ns


def ingest_human_video(
    folder: str | Path,
    workspace: str | Path,
    *,
    task: str | None = None,
    instruction: str | None = None,
    fps: float | None = None,
    source_fps: float | None = None,
    calibration: str | Path | None = None,
    keypoints: str | Path | None = None,
    subgoals: str | Path | None = None,
    name: str | None = None,
    operator: str | None = None,
    closed_below_m: float = 0.03,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Import one human demonstration folder as a ``human`` episode (``embodiment="human-hand"``),
    named ``name`` (default: the folder's name); an existing episode of that name is refused unless
    ``overwrite``.

    ``fps`` is the output step rate (default: the frames' rate, ``source_fps`` or meta ``fps``,
    default 15). Sub-goal ``step`` numbers are frame indices; each sub-goal keeps the keypoints of
    its annotated frame and lands on the output step showing that frame or the one just before.
    Open/closed comes from the file's ``closed`` array, else thumb-index distance < ``closed_below_m``.
    """
    folder = Path(folder)
    demo = _inspect(folder, Path(calibration) if calibration else None, Path(keypoints) if keypoints else None,
                    Path(subgoals) if subgoals else None)
    meta = demo.meta
    task = task or meta.get("task")
    if not task:
        raise IngestError(f"human video {folder}: no task (give --task or 'task' in meta.yaml)")
    src_fps, out_fps, times, idx = _clock(demo, fps, source_fps)
    opening = np.linalg.norm(demo.keypoints[:, 1] - demo.keypoints[:, 2], axis=1)   # thumb tip - index tip
    closed = demo.closed if demo.closed is not None else opening < closed_below_m
    start_ns = _start_ns(demo)
    info = EpisodeInfo(
        kind="human", embodiment="human-hand", task=str(task),
        instruction=str(instruction if instruction is not None else meta.get("instruction", "")),
        objects=[str(o) for o in meta.get("objects", [])], variant=str(meta.get("variant", "")), source="real",
        fps=out_fps, operator=str(operator or meta.get("operator", "")),
        episode_id=episode_id_for("human-video", source_fingerprint(folder), out_fps),
        extra={"ingested_from": str(folder), "ingest_format": "human-video", "source_fps": repr(src_fps),
               "keypoint_frame": demo.keypoint_frame, "subgoals": "annotation" if demo.subgoals else "none"},
    )
    out_name = safe_name(name or folder.name)
    batch = OutputBatch.for_workspace(workspace, overwrite=overwrite)
    batch.check_free([out_name])
    from ghost_logs.log.writer import EpisodeWriter

    with batch, EpisodeWriter(batch.reserve(out_name), info, cameras=demo.cameras, start_time_ns=start_ns) as w:
        for k in tqdm(range(len(idx)), desc=f"write {out_name}", unit="step", disable=None if progress else True,
                      leave=False):
            i = int(idx[k])
            color = {c: read_image_file(files[i], f"camera {c!r} colour", depth=False) for c, files in demo.color.items()}
            depth = {c: read_image_file(files[i], f"camera {c!r} depth", depth=True) for c, files in demo.depth.items()}
            w.write_step(keypoints=demo.keypoints[i], keypoint_source="tracker", keypoint_confidence=demo.confidence[i],
                         gripper_opening_m=float(opening[i]), gripper_closed=bool(closed[i]), color=color,
                         depth_mm=depth, log_time_ns=start_ns + int(times[k]))
        for n, (frame, label) in enumerate(demo.subgoals):
            step = int(np.searchsorted(idx, frame, side="right")) - 1
            w.write_subgoal(SubGoal(index=n, step=max(step, 0), label=label, keypoints=demo.keypoints[frame],
                                    source="annotation"))
        w.finish(meta.get("outcome") or EpisodeOutcome())
    return batch.written[0]
