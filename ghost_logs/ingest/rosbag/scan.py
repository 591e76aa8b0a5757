"""Pass 1 of the rosbag importer: read every mapped topic's timestamps, decode the small messages
and the first image of each camera, and check the input — topics present with the expected
types, calibration for every camera, image sizes — before anything is written.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from ghost_logs.errors import IngestError
from ghost_logs.ingest.common import camera_spec_from_dict
from ghost_logs.ingest.mapping import CameraMapping, RosbagMapping
from ghost_logs.ingest.rosbag.bag import (
    IMAGE_TYPES,
    T_ARRAYS,
    T_BOOL,
    T_CAMERA_INFO,
    T_FLOATS,
    T_JOINTS,
    T_POSE,
    T_POSE_ARRAY,
    T_STRING,
    decode_color,
    decode_depth,
    header_stamp_ns,
    msg_field,
    stamp_ns,
)
from ghost_logs.ingest.rosbag.tf import TfBuffer
from ghost_logs.log.records import CameraSpec

log = logging.getLogger(__name__)


@dataclass
class Stream:
    topic: str
    msgtype: str
    what: str
    t_ns: list[int] = field(default_factory=list)
    bag_ns: list[int] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)   # decoded values; None for images
    header_zero: bool = False

    def times(self) -> np.ndarray:
        return np.asarray(self.t_ns, dtype=np.int64)


@dataclass
class Scan:
    bag: Path                           # the (first) bag, for messages
    parts: list[Path]                   # every file of the recording
    ros2: bool
    streams: dict[str, Stream]
    tf: TfBuffer
    cameras: list[CameraSpec]
    camera_src: dict[str, CameraMapping]
    first_ns: int
    bag_start_ns: int


@dataclass
class _Raw:
    """What the message pass collects besides the streams."""

    tf: TfBuffer = field(default_factory=TfBuffer)
    first_image: dict[str, Any] = field(default_factory=dict)
    infos: dict[str, Any] = field(default_factory=dict)


def _accept(msgtype: str, allowed: tuple[str, ...], topic: str, what: str, bag: Path) -> None:
    if msgtype not in allowed:
        raise IngestError(
            f"bag {bag}: topic {topic} ({what}) has type {msgtype}; expected {' or '.join(allowed)}"
        )


def _check_topics(topics: dict[str, Any], m: RosbagMapping, bag: Path) -> None:
    """Every mapped topic is in the bag, with a type the importer reads for that purpose."""
    missing = [f"{t} ({what})" for t, what in m.topics().items() if t not in topics]
    if missing:
        have = ", ".join(f"{t} [{i.msgtype}]" for t, i in sorted(topics.items())) or "none"
        raise IngestError(f"bag {bag}: mapping {m.source_path or ''} names topic(s) not in the bag: "
                          f"{'; '.join(missing)}. The bag has: {have}")

    def msgtype(t: str) -> str:
        return str(topics[t].msgtype)

    checks: list[tuple[str | None, tuple[str, ...], str]] = []
    for c in m.cameras.values():
        checks += [(c.color, IMAGE_TYPES, f"camera {c.name!r} colour"), (c.depth, IMAGE_TYPES, f"camera {c.name!r} depth"),
                   (c.camera_info, (T_CAMERA_INFO,), f"camera {c.name!r} camera_info")]
    checks += [
        (m.joints.topic, (T_JOINTS,), "joints"),
        (m.end_effector.pose_topic, (T_POSE,), "end-effector pose"),
        (m.end_effector.keypoints_topic, (T_POSE_ARRAY,), "keypoints"),
        (m.gripper.topic, (*T_FLOATS, T_JOINTS), "gripper"),
        (m.gripper.closed_topic, (T_BOOL,), "gripper closed"),
        (m.action.topic, (*T_ARRAYS, T_POSE), "action"),
        (m.episodes.marker_topic, (T_BOOL, T_STRING), "episode marker"),
    ]
    for topic, allowed, what in checks:
        if topic:
            _accept(msgtype(topic), allowed, topic, what, bag)
    if m.gripper.topic and msgtype(m.gripper.topic) == T_JOINTS and not m.gripper.joint:
        raise IngestError(f"bag {bag}: gripper topic {m.gripper.topic} is a JointState; name gripper.joint too")


def _read_messages(reader: Any, m: RosbagMapping, streams: dict[str, Stream], bag: Path) -> _Raw:
    """One pass over the mapped topics and tf: stamps of everything, decoded small messages."""
    topics, ros2 = reader.topics, bool(reader.is2)
    tf_topics = [t for t in ("/tf_static", "/tf") if t in topics]
    conns = [c for c in reader.connections if c.topic in streams or c.topic in tf_topics]
    image_topics = {c.color for c in m.cameras.values()} | {c.depth for c in m.cameras.values() if c.depth}
    raw_out = _Raw()
    for conn, bag_ns, raw in tqdm(reader.messages(connections=conns), total=sum(c.msgcount for c in conns),
                                  desc=f"scan {bag.name}", unit="msg", disable=None, leave=False):
        topic = conn.topic
        if topic in tf_topics:
            msg = reader.deserialize(raw, conn.msgtype)
            for tf in msg.transforms:
                raw_out.tf.add(tf, static=topic == "/tf_static")
            if topic not in streams:
                continue
        s = streams[topic]
        value: Any = None
        if topic in image_topics:  # Image and CompressedImage both start with a header
            stamp = header_stamp_ns(raw, ros2)
            if topic not in raw_out.first_image:
                raw_out.first_image[topic] = reader.deserialize(raw, conn.msgtype)
        else:
            msg = reader.deserialize(raw, conn.msgtype)
            # header-less types (Float64, Bool, String) only have the receive time
            stamp = stamp_ns(msg.header.stamp) if hasattr(msg, "header") else bag_ns
            if conn.msgtype == T_CAMERA_INFO:
                raw_out.infos.setdefault(topic, msg)
            else:
                value = msg
        if m.time == "bag":
            stamp = bag_ns
        elif stamp == 0:
            s.header_zero = True
        s.t_ns.append(stamp)
        s.bag_ns.append(bag_ns)
        s.values.append(value)
    for s in streams.values():
        if not s.t_ns:
            raise IngestError(f"bag {bag}: topic {s.topic} ({s.what}) has no messages")
        if s.header_zero:
            # A publisher that never sets header.stamp; its receive time is the best capture time left.
            log.warning("bag %s: %s has zero header stamps; using the bag's receive times", bag, s.topic)
            s.t_ns = list(s.bag_ns)
    return raw_out


def _intrinsics(c: CameraMapping, info: Any, where: str) -> dict[str, Any]:
    """K, D and size from the camera's CameraInfo (plumb_bob only), as defaults for its calibration."""
    if info is None:
        return {}
    model = str(info.distortion_model)
    D = np.asarray(msg_field(info, "d", "D"), dtype=np.float64)
    # the platform's geometry is plumb_bob (k1, k2, p1, p2, k3); other models would be misread
    if model not in ("plumb_bob", "") and np.any(D != 0) and "D" not in c.calibration:
        raise IngestError(
            f"{where}: camera {c.name!r}: distortion model {model!r} on {c.camera_info} is not supported "
            "(plumb_bob only); rectify the images, or give calibration K and D (plumb_bob) in the mapping"
        )
    return dict(K=np.asarray(msg_field(info, "k", "K"), dtype=np.float64).reshape(3, 3), D=D,
                width=int(info.width), height=int(info.height))


def _camera_spec(c: CameraMapping, m: RosbagMapping, streams: dict[str, Stream], raw: _Raw, bag: Path) -> CameraSpec:
    """One camera's calibration (mapping over camera_info and /tf_static), checked against its images."""
    where = f"bag {bag}"
    info = raw.infos.get(c.camera_info) if c.camera_info else None
    defaults = _intrinsics(c, info, where)
    frame = c.frame or (info.header.frame_id.lstrip("/") if info is not None and info.header.frame_id else None)
    if "T_world_optical" not in c.calibration and frame:
        T = raw.tf.lookup(m.world_frame, frame, None)
        if T is None and raw.tf.knows(frame):
            raise IngestError(
                f"{where}: camera {c.name!r}: frame {frame!r} is not connected to {m.world_frame!r} by "
                "/tf_static; give calibration.T_world_optical in the mapping"
            )
        if T is not None:
            defaults["T_world_optical"] = T
    rgb, src_fmt = decode_color(raw.first_image[c.color], streams[c.color].msgtype, f"{where}: {c.color}")
    fmt = c.color_format or ("jpeg" if src_fmt == "jpeg" else "png")
    spec = camera_spec_from_dict(c.name, {**c.calibration, "color_format": fmt, "has_depth": bool(c.depth)},
                                 where, **defaults)
    if rgb.shape[:2] != (spec.height, spec.width):
        raise IngestError(f"{where}: camera {c.name!r}: images on {c.color} are {rgb.shape[1]}x{rgb.shape[0]} "
                          f"but the calibration says {spec.width}x{spec.height}")
    if c.depth:
        d = decode_depth(raw.first_image[c.depth], streams[c.depth].msgtype, f"{where}: {c.depth}")
        if d.shape != (spec.height, spec.width):
            raise IngestError(
                f"{where}: camera {c.name!r}: depth on {c.depth} is {d.shape[1]}x{d.shape[0]}, colour is "
                f"{spec.width}x{spec.height}; the platform stores depth registered to colour — register it first"
            )
    return spec


def scan(reader: Any, m: RosbagMapping, parts: list[Path]) -> Scan:
    """Pass 1: check the mapping against the bag, read its small messages and calibrate its cameras."""
    bag = parts[0]
    topics = reader.topics
    _check_topics(topics, m, bag)
    streams = {t: Stream(t, str(topics[t].msgtype), what) for t, what in m.topics().items()}
    raw = _read_messages(reader, m, streams, bag)
    cameras = [_camera_spec(c, m, streams, raw, bag) for c in m.cameras.values()]
    first_ns = min(min(s.t_ns) for s in streams.values())
    return Scan(bag, parts, bool(reader.is2), streams, raw.tf, cameras, dict(m.cameras), first_ns,
                int(reader.start_time))
