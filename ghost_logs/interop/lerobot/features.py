"""Our steps as LeRobot features: the feature table of info.json, the Parquet schema, one row per
step, and the per-episode stats LeRobot normalises with.

Numbers are float64 (LeRobot's own recordings use float32): the export must give back every
state, action and keypoint exactly. Frames are PNG in the row (LeRobot's ``image`` dtype) or mp4
(``video``, written by ``video.Mp4Track``); depth is always a 16-bit PNG of millimetres in the row
under ``observation.depth.<camera>`` (lossless: no mp4 codec LeRobot reads keeps 16 bits).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ghost_logs.log.records import Step

STATE = "observation.state"
ACTION = "action"
KEYPOINTS = "observation.keypoints"
KEYPOINT_CONFIDENCE = "observation.keypoint_confidence"
GRIPPER_OPENING = "observation.gripper_opening_m"
GRIPPER_CLOSED = "observation.gripper_closed"
EE_POSE = "observation.ee_pose"
SUBGOAL_INDEX = "subgoal.index"
SUBGOAL_LABEL = "subgoal.label"
OUTCOME = "outcome.event"
LOG_TIME = "ghost.log_time_ns"
ACTION_NAMES = ["x", "y", "z", "r6d_0", "r6d_1", "r6d_2", "r6d_3", "r6d_4", "r6d_5", "gripper_opening_m"]
KEYPOINT_STATE_NAMES = [f"{k}_{a}" for k in ("kp0", "kp1", "kp2", "kp3") for a in "xyz"] + ["gripper_opening_m"]
# outcome.event per step: what the step outcome decided at this step says
NO_OUTCOME, FAILED, SUCCEEDED = -1, 0, 1


def image_key(camera: str) -> str:
    return f"observation.images.{camera}"


def depth_key(camera: str) -> str:
    return f"observation.depth.{camera}"


@dataclass(frozen=True)
class Layout:
    """What the dataset holds: the state's meaning and names, the cameras (name -> (H, W)), depth."""

    state_kind: str                 # "joints": joint positions; "keypoints": 4x3 keypoints + opening
    state_names: list[str]
    cameras: dict[str, tuple[int, int]] = field(default_factory=dict)
    depth: tuple[str, ...] = ()
    video: str = "images"           # "images": PNG in the rows; a codec: mp4 files (``video.CODECS``)
    fps: float = 0.0                # the mp4 files' rate (video only)

    def features(self) -> dict[str, dict[str, Any]]:
        f: dict[str, dict[str, Any]] = {
            STATE: {"dtype": "float64", "shape": [len(self.state_names)], "names": list(self.state_names)},
            ACTION: {"dtype": "float64", "shape": [10], "names": ACTION_NAMES},
            KEYPOINTS: {"dtype": "float64", "shape": [4, 3], "names": ["keypoint", "xyz_m"]},
            KEYPOINT_CONFIDENCE: {"dtype": "float64", "shape": [4], "names": ["keypoint"]},
            GRIPPER_OPENING: {"dtype": "float64", "shape": [1], "names": None},
            GRIPPER_CLOSED: {"dtype": "bool", "shape": [1], "names": None},
            EE_POSE: {"dtype": "float64", "shape": [4, 4], "names": ["row", "col"]},
            SUBGOAL_INDEX: {"dtype": "int64", "shape": [1], "names": None},
            SUBGOAL_LABEL: {"dtype": "string", "shape": [1], "names": None},
            OUTCOME: {"dtype": "int64", "shape": [1], "names": None},
            LOG_TIME: {"dtype": "int64", "shape": [1], "names": None},
        }
        for cam, (h, w) in self.cameras.items():
            f[image_key(cam)] = {"dtype": "image", "shape": [h, w, 3], "names": ["height", "width", "channels"]}
            if self.video != "images":
                from ghost_logs.interop.lerobot.video import feature_info

                f[image_key(cam)] |= {"dtype": "video", "info": feature_info(self.video, self.fps)}
        for cam in self.depth:
            h, w = self.cameras[cam]
            f[depth_key(cam)] = {"dtype": "image", "shape": [h, w, 1], "names": ["height", "width", "channels"],
                                 "info": {"encoding": "png16", "unit": "mm"}}
        f["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
        for k in ("frame_index", "episode_index", "index", "task_index"):
            f[k] = {"dtype": "int64", "shape": [1], "names": None}
        return f


def arrow_type(feature: dict[str, Any]) -> Any:
    """The Parquet column type of a feature, as LeRobot's own writer (via Hugging Face datasets) makes it."""
    import pyarrow as pa

    dtype, shape = feature["dtype"], list(feature["shape"])
    if dtype in ("image", "video"):
        return pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    scalar = {"float64": pa.float64(), "float32": pa.float32(), "int64": pa.int64(), "bool": pa.bool_(),
              "string": pa.string()}[dtype]
    if shape == [1]:
        return scalar
    t = scalar
    for n in reversed(shape):
        t = pa.list_(t, n)
    return t


def arrow_schema(features: dict[str, dict[str, Any]]) -> Any:
    import pyarrow as pa

    return pa.schema([(k, arrow_type(v)) for k, v in features.items() if v["dtype"] != "video"])


def png(img: np.ndarray) -> bytes:
    """Lossless PNG of an (H, W, 3) uint8 RGB or (H, W) uint16 frame."""
    import cv2

    ok, buf = cv2.imencode(".png", img[:, :, ::-1] if img.ndim == 3 else img)
    if not ok:  # pragma: no cover - cv2 encodes every uint8/uint16 array
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def state_of(step: Step, layout: Layout) -> np.ndarray:
    if layout.state_kind == "joints":
        return np.asarray(step.joints.position, dtype=np.float64)
    return np.concatenate([np.asarray(step.keypoints, dtype=np.float64).reshape(-1), [float(step.gripper_opening_m)]])


def step_row(step: Step, layout: Layout, subgoal: tuple[int, str], outcome: int) -> dict[str, Any]:
    """One frame's values (no index columns): ``subgoal`` (index, label) the step heads for, ``outcome``
    one of NO_OUTCOME, FAILED, SUCCEEDED."""
    nan = np.full(10, np.nan)
    row: dict[str, Any] = {
        STATE: state_of(step, layout).tolist(),
        ACTION: (nan if step.action is None else np.asarray(step.action, dtype=np.float64)).tolist(),
        KEYPOINTS: np.asarray(step.keypoints, dtype=np.float64).tolist(),
        KEYPOINT_CONFIDENCE: (np.ones(4) if step.keypoint_confidence is None
                              else np.asarray(step.keypoint_confidence, dtype=np.float64)).tolist(),
        GRIPPER_OPENING: float(step.gripper_opening_m),
        GRIPPER_CLOSED: bool(step.gripper_closed),
        EE_POSE: (np.full((4, 4), np.nan) if step.ee_pose is None else np.asarray(step.ee_pose)).tolist(),
        SUBGOAL_INDEX: int(subgoal[0]),
        SUBGOAL_LABEL: subgoal[1],
        OUTCOME: int(outcome),
        LOG_TIME: int(step.log_time_ns),
    }
    for cam in layout.cameras if layout.video == "images" else ():  # else in the mp4 files
        row[image_key(cam)] = {"bytes": png(step.color[cam]), "path": None}
    for cam in layout.depth:
        row[depth_key(cam)] = {"bytes": png(step.depth_mm[cam]), "path": None}
    return row


# --------------------------------------------------------------------------- stats
NUMERIC = ("float64", "float32", "int64", "bool")


def numeric_stats(values: np.ndarray) -> dict[str, Any]:
    """min, max, mean, std, count over axis 0 of (T, ...) values; NaN (no action logged) left out."""
    v = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(v)
    count = int(finite.all(axis=tuple(range(1, v.ndim))).sum()) if v.ndim > 1 else int(finite.sum())
    if not finite.any():
        z = np.zeros(v.shape[1:])
        return {"min": z, "max": z, "mean": z, "std": z, "count": np.array([count])}
    return {"min": np.nanmin(v, axis=0), "max": np.nanmax(v, axis=0), "mean": np.nanmean(v, axis=0),
            "std": np.nanstd(v, axis=0), "count": np.array([count])}


def image_stats(sums: np.ndarray, sq_sums: np.ndarray, mins: np.ndarray, maxs: np.ndarray, n: int) -> dict[str, Any]:
    """Per-channel stats of frames scaled to [0, 1], shaped (3, 1, 1) as LeRobot's normaliser wants."""
    mean = sums / n
    std = np.sqrt(np.maximum(sq_sums / n - mean**2, 0.0))
    return {k: v.reshape(3, 1, 1) for k, v in
            (("min", mins), ("max", maxs), ("mean", mean), ("std", std))} | {"count": np.array([n])}


def aggregate(stats: list[dict[str, Any]]) -> dict[str, Any]:
    """Dataset stats from per-episode stats: count-weighted mean, pooled variance."""
    counts = np.array([float(s["count"][0]) for s in stats])
    if counts.sum() == 0:
        return stats[0]
    w = counts / counts.sum()
    means = np.stack([s["mean"] for s in stats])
    mean = np.tensordot(w, means, axes=1)
    var = np.tensordot(w, np.stack([s["std"] ** 2 for s in stats]) + (means - mean) ** 2, axes=1)
    used = [s for s, c in zip(stats, counts, strict=True) if c > 0]
    return {"min": np.min([s["min"] for s in used], axis=0), "max": np.max([s["max"] for s in used], axis=0),
            "mean": mean, "std": np.sqrt(var), "count": np.array([int(counts.sum())])}


def jsonable(stats: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    return {k: {s: np.asarray(v).tolist() for s, v in d.items()} for k, d in stats.items()}
