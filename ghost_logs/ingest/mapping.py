"""The YAML mapping that tells ``ghost ingest rosbag`` what a bag's topics mean.

See ``docs/ingest.md`` for a full example. Parsing checks the mapping on its own (types, units,
unknown keys); :mod:`ghost_logs.ingest.rosbag` then checks it against the bag before writing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ghost_logs.errors import IngestError
from ghost_logs.ingest.common import (
    GripperKeypointModel,
    check_keys,
    gripper_model_from_dict,
    load_structured,
    require_mapping,
)
from ghost_logs.log.records import KINDS


@dataclass
class CameraMapping:
    name: str
    color: str
    depth: str | None = None
    camera_info: str | None = None
    frame: str | None = None          # tf frame of the optical frame; default: camera_info's frame_id
    color_format: str | None = None   # png | jpeg; default keeps jpeg sources jpeg, raw ones png
    calibration: dict[str, Any] = field(default_factory=dict)


@dataclass
class EndEffectorMapping:
    pose_topic: str | None = None       # geometry_msgs/PoseStamped
    tf_frame: str | None = None         # world -> tf_frame looked up in /tf and /tf_static
    keypoints_topic: str | None = None  # geometry_msgs/PoseArray of 4 poses (positions used)
    gripper: GripperKeypointModel = field(default_factory=GripperKeypointModel)


@dataclass
class GripperMapping:
    topic: str | None = None            # std_msgs/Float32|Float64 or sensor_msgs/JointState
    joint: str | None = None            # joint name when topic is a JointState
    scale: float = 1.0                  # opening_m = scale * value + offset
    offset: float = 0.0
    closed_below_m: float = 0.01
    open_above_m: float | None = None   # sub-goal hysteresis: re-opened above this (default +5 mm)
    closed_topic: str | None = None     # std_msgs/Bool, overrides the threshold when given


@dataclass
class ActionMapping:
    topic: str | None = None            # std_msgs/Float64MultiArray (10 values) or PoseStamped
    derive: str | None = None           # "next_ee_pose": the next step's pose and opening


@dataclass
class RangeMapping:
    start_s: float
    end_s: float
    name: str | None = None
    task: str | None = None
    instruction: str | None = None


@dataclass
class EpisodesMapping:
    split: str = "whole"                # whole | marker | ranges
    marker_topic: str | None = None     # std_msgs/Bool (true starts, false ends) or String start/stop
    ranges: list[RangeMapping] = field(default_factory=list)


@dataclass
class RosbagMapping:
    task: str
    cameras: list[CameraMapping]
    instruction: str = ""
    kind: str = "teleop"
    embodiment: str = "aloha-right"
    operator: str = ""
    objects: list[str] = field(default_factory=list)
    variant: str = ""
    fps: float = 15.0
    time: str = "header"                # header | bag: which clock places messages on the step clock
    max_staleness_s: float = 0.5
    world_frame: str = "world"
    name: str | None = None             # output name prefix; default: the bag's name
    joints_topic: str | None = None
    joint_names: list[str] | None = None
    end_effector: EndEffectorMapping = field(default_factory=EndEffectorMapping)
    gripper: GripperMapping = field(default_factory=GripperMapping)
    action: ActionMapping = field(default_factory=ActionMapping)
    episodes: EpisodesMapping = field(default_factory=EpisodesMapping)
    source_path: str = ""

    def topics(self) -> dict[str, str]:
        """``{topic: what it is for}`` of every topic the mapping names."""
        out: dict[str, str] = {}
        for c in self.cameras:
            out[c.color] = f"camera {c.name!r} colour"
            if c.depth:
                out[c.depth] = f"camera {c.name!r} depth"
            if c.camera_info:
                out[c.camera_info] = f"camera {c.name!r} camera_info"
        for topic, what in (
            (self.joints_topic, "joints"), (self.end_effector.pose_topic, "end-effector pose"),
            (self.end_effector.keypoints_topic, "keypoints"), (self.gripper.topic, "gripper"),
            (self.gripper.closed_topic, "gripper closed state"), (self.action.topic, "action"),
            (self.episodes.marker_topic, "episode marker"),
        ):
            if topic:
                out.setdefault(topic, what)
        return out


def _str(d: dict[str, Any], key: str, where: str, default: str | None = None) -> str | None:
    v = d.get(key, default)
    if v is None:
        return None
    if not isinstance(v, str) or not v:
        raise IngestError(f"{where}: '{key}' must be a non-empty string, got {v!r}")
    return v


def _num(d: dict[str, Any], key: str, where: str, default: float, *, positive: bool = False) -> float:
    v = d.get(key, default)
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise IngestError(f"{where}: '{key}' must be a number, got {v!r}") from None
    if not math.isfinite(f) or (positive and f <= 0):
        raise IngestError(f"{where}: '{key}' must be a {'positive ' if positive else ''}finite number, got {v!r}")
    return f


TOP_KEYS = {
    "task", "instruction", "kind", "embodiment", "operator", "objects", "variant", "fps", "time",
    "max_staleness_s", "world_frame", "name", "cameras", "joints", "end_effector", "gripper", "action", "episodes",
}


def parse_mapping(data: object, where: str = "mapping", *, task: str | None = None) -> RosbagMapping:
    """Build a :class:`RosbagMapping` from parsed YAML; ``task`` (e.g. from ``--task``) overrides."""
    d = require_mapping(data, where)
    check_keys(d, TOP_KEYS, where)
    task = task or d.get("task")
    if not task or not isinstance(task, str):
        raise IngestError(f"{where}: no 'task' given (e.g. task: mug-in-bin), and none passed with --task")
    kind = str(d.get("kind", "teleop"))
    if kind not in KINDS:
        raise IngestError(f"{where}: kind {kind!r} is not one of {', '.join(KINDS)}")
    time_source = str(d.get("time", "header"))
    if time_source not in ("header", "bag"):
        raise IngestError(f"{where}: time must be 'header' (capture stamps) or 'bag' (receive time), got {time_source!r}")

    cams_raw = require_mapping(d.get("cameras"), f"{where}: cameras")
    if not cams_raw:
        raise IngestError(f"{where}: no 'cameras' mapped; name at least one camera's colour topic")
    cameras = []
    for name, c in cams_raw.items():
        cw = f"{where}: cameras.{name}"
        c = require_mapping(c, cw)
        check_keys(c, {"color", "depth", "camera_info", "frame", "color_format", "calibration"}, cw)
        color = _str(c, "color", cw)
        if color is None:
            raise IngestError(f"{cw}: 'color' topic is required")
        fmt = _str(c, "color_format", cw)
        if fmt not in (None, "png", "jpeg"):
            raise IngestError(f"{cw}: color_format must be png or jpeg, got {fmt!r}")
        cameras.append(CameraMapping(
            name=str(name), color=color, depth=_str(c, "depth", cw), camera_info=_str(c, "camera_info", cw),
            frame=_str(c, "frame", cw), color_format=fmt,
            calibration=require_mapping(c.get("calibration"), f"{cw}.calibration"),
        ))

    j = require_mapping(d.get("joints"), f"{where}: joints")
    check_keys(j, {"topic", "names"}, f"{where}: joints")
    names = j.get("names")
    if names is not None and (not isinstance(names, list) or not all(isinstance(n, str) for n in names)):
        raise IngestError(f"{where}: joints.names must be a list of joint names")

    e = require_mapping(d.get("end_effector"), f"{where}: end_effector")
    ew = f"{where}: end_effector"
    check_keys(e, {"pose_topic", "tf_frame", "keypoints_topic", "gripper_geometry"}, ew)
    ee = EndEffectorMapping(
        pose_topic=_str(e, "pose_topic", ew), tf_frame=_str(e, "tf_frame", ew),
        keypoints_topic=_str(e, "keypoints_topic", ew), gripper=gripper_model_from_dict(e.get("gripper_geometry"), ew),
    )
    if ee.pose_topic and ee.tf_frame:
        raise IngestError(f"{ew}: give either pose_topic or tf_frame, not both")
    if not (ee.pose_topic or ee.tf_frame or ee.keypoints_topic):
        raise IngestError(
            f"{ew}: keypoints need a source; give pose_topic (PoseStamped), tf_frame (a frame in /tf) "
            "or keypoints_topic (PoseArray of 4 points)"
        )

    g = require_mapping(d.get("gripper"), f"{where}: gripper")
    gw = f"{where}: gripper"
    check_keys(g, {"topic", "joint", "scale", "offset", "closed_below_m", "open_above_m", "closed_topic"}, gw)
    gripper = GripperMapping(
        topic=_str(g, "topic", gw), joint=_str(g, "joint", gw), scale=_num(g, "scale", gw, 1.0),
        offset=_num(g, "offset", gw, 0.0), closed_below_m=_num(g, "closed_below_m", gw, 0.01),
        open_above_m=_num(g, "open_above_m", gw, 0.0) if "open_above_m" in g else None,
        closed_topic=_str(g, "closed_topic", gw),
    )
    if gripper.open_above_m is not None and gripper.open_above_m <= gripper.closed_below_m:
        raise IngestError(f"{gw}: open_above_m ({gripper.open_above_m}) must be above closed_below_m "
                          f"({gripper.closed_below_m})")
    if not gripper.topic and not ee.keypoints_topic:
        raise IngestError(
            f"{gw}: a gripper opening is needed to place the fingertip keypoints from a pose; "
            "map gripper.topic (Float32/Float64 or JointState with gripper.joint)"
        )

    a = require_mapping(d.get("action"), f"{where}: action")
    aw = f"{where}: action"
    check_keys(a, {"topic", "from"}, aw)
    action = ActionMapping(topic=_str(a, "topic", aw), derive=_str(a, "from", aw))
    if action.topic and action.derive:
        raise IngestError(f"{aw}: give either topic or from, not both")
    if action.derive not in (None, "next_ee_pose"):
        raise IngestError(f"{aw}: 'from' must be next_ee_pose, got {action.derive!r}")
    if action.derive and not (ee.pose_topic or ee.tf_frame):
        raise IngestError(f"{aw}: from: next_ee_pose needs end_effector.pose_topic or tf_frame")

    s = require_mapping(d.get("episodes"), f"{where}: episodes")
    sw = f"{where}: episodes"
    check_keys(s, {"split", "marker_topic", "ranges"}, sw)
    split = str(s.get("split", "whole"))
    if split not in ("whole", "marker", "ranges"):
        raise IngestError(f"{sw}: split must be whole, marker or ranges, got {split!r}")
    ranges = []
    for i, r in enumerate(s.get("ranges") or []):
        rw = f"{sw}.ranges[{i}]"
        r = require_mapping(r, rw)
        check_keys(r, {"start_s", "end_s", "name", "task", "instruction"}, rw)
        if "start_s" not in r or "end_s" not in r:
            raise IngestError(f"{rw}: give start_s and end_s (seconds from the bag's first message)")
        rg = RangeMapping(_num(r, "start_s", rw, 0.0), _num(r, "end_s", rw, 0.0), _str(r, "name", rw),
                          _str(r, "task", rw), r.get("instruction"))
        if rg.end_s <= rg.start_s:
            raise IngestError(f"{rw}: end_s ({rg.end_s}) must be after start_s ({rg.start_s})")
        ranges.append(rg)
    episodes = EpisodesMapping(split=split, marker_topic=_str(s, "marker_topic", sw), ranges=ranges)
    if split == "marker" and not episodes.marker_topic:
        raise IngestError(f"{sw}: split: marker needs marker_topic (std_msgs/Bool or std_msgs/String)")
    if split == "ranges" and not ranges:
        raise IngestError(f"{sw}: split: ranges needs a list of ranges: [{{start_s: 0, end_s: 12.5}}]")

    objects = d.get("objects", [])
    if not isinstance(objects, list):
        raise IngestError(f"{where}: objects must be a list of names")
    return RosbagMapping(
        task=task, cameras=cameras, instruction=str(d.get("instruction", "") or ""), kind=kind,
        embodiment=str(d.get("embodiment", "aloha-right")), operator=str(d.get("operator", "") or ""),
        objects=[str(o) for o in objects], variant=str(d.get("variant", "") or ""),
        fps=_num(d, "fps", where, 15.0, positive=True), time=time_source,
        max_staleness_s=_num(d, "max_staleness_s", where, 0.5, positive=True),
        world_frame=str(d.get("world_frame", "world")).lstrip("/"), name=_str(d, "name", where),
        joints_topic=_str(j, "topic", f"{where}: joints"), joint_names=names, end_effector=ee, gripper=gripper,
        action=action, episodes=episodes,
    )


def load_mapping(path: str | Path, *, task: str | None = None) -> RosbagMapping:
    path = Path(path)
    m = parse_mapping(load_structured(path, "mapping"), f"mapping {path}", task=task)
    m.source_path = str(path)
    return m
