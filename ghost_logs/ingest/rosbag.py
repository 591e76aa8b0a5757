"""``ghost ingest rosbag``: ROS 1 ``.bag`` files and ROS 2 bag folders -> platform episodes.

Two passes over the bag. The first reads every mapped topic's timestamps, decodes all small
messages (tf, camera_info, joints, poses, gripper, action, markers) and the first image of each
camera, and checks the whole input: topics present with the expected types, calibration for
every camera, image sizes, enough data in every episode. Only then does the second pass stream
the selected images into the writer, one episode at a time, holding just the frames the next
steps need.

Messages are put on a fixed step clock at the mapping's ``fps`` by *nearest previous* message:
step ``k`` at ``t0 + k / fps`` shows, for every stream, the latest message captured at or before
that time — what a policy running at that rate would have seen (the paper records at 30 Hz and
keeps every other frame for 15 Hz this way).
"""

from __future__ import annotations

import logging
import struct
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from ghost_logs.errors import IngestError
from ghost_logs.ingest.common import (
    OutputBatch,
    action_from_pose,
    camera_spec_from_dict,
    depth_m_to_mm,
    episode_id_for,
    gripper_subgoals,
    nearest_previous,
    pose_matrix,
    safe_name,
    source_fingerprint,
    step_times,
    to_rgb8,
)
from ghost_logs.ingest.mapping import CameraMapping, RosbagMapping, load_mapping
from ghost_logs.log.records import CameraSpec, EpisodeInfo, EpisodeOutcome, JointState, SubGoal

log = logging.getLogger(__name__)

T_IMAGE = "sensor_msgs/msg/Image"
T_COMPRESSED = "sensor_msgs/msg/CompressedImage"
T_CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
T_JOINTS = "sensor_msgs/msg/JointState"
T_POSE = "geometry_msgs/msg/PoseStamped"
T_POSE_ARRAY = "geometry_msgs/msg/PoseArray"
T_TF = "tf2_msgs/msg/TFMessage"
T_BOOL = "std_msgs/msg/Bool"
T_STRING = "std_msgs/msg/String"
T_FLOATS = ("std_msgs/msg/Float32", "std_msgs/msg/Float64")
T_ARRAYS = ("std_msgs/msg/Float64MultiArray", "std_msgs/msg/Float32MultiArray")
IMAGE_TYPES = (T_IMAGE, T_COMPRESSED)

MARKER_START = ("start", "begin", "started")
MARKER_STOP = ("stop", "end", "ended", "done")


# --------------------------------------------------------------------------- bag access
def _open_reader(bags: Sequence[Path]) -> Any:
    """One reader over a ROS 2 bag, a ROS 1 bag, or the parts of a split ROS 1 recording."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag = bags[0]
    if len(bags) > 1 and any(b.suffix != ".bag" for b in bags):
        raise IngestError(f"bags {', '.join(map(str, bags))}: several inputs are read as one split ROS 1 "
                          "recording and must all be .bag files; import ROS 2 bags one at a time")
    for b in bags:
        if not b.exists():
            raise IngestError(f"bag {b}: not found")
    try:
        # ROS 2 sqlite bags need a typestore when they carry no message definitions; ROS 1 bags
        # and mcap bags bring theirs.
        reader = AnyReader(list(bags), default_typestore=get_typestore(Stores.ROS2_JAZZY))
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated types for unreadable input
        raise IngestError(f"bag {bag}: not a readable ROS 1 or ROS 2 bag: {exc}") from None
    return reader


def _header_stamp_ns(raw: bytes | memoryview, ros2: bool) -> int:
    """Capture stamp of a message whose first field is ``std_msgs/Header``, without deserializing.

    Images are the bulk of a bag; reading their stamps from the first bytes keeps pass 1 cheap.
    ROS 1: ``uint32 seq, uint32 sec, uint32 nsec``; CDR: 4-byte encapsulation, ``int32 sec, uint32 nsec``.
    """
    if ros2:
        endian = "<" if raw[1] == 1 else ">"
        sec, nsec = struct.unpack_from(f"{endian}iI", raw, 4)
    else:
        sec, nsec = struct.unpack_from("<II", raw, 4)
    return int(sec) * 1_000_000_000 + int(nsec)


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _tf_matrix(tf: Any) -> np.ndarray:
    t, q = tf.translation, tf.rotation
    return pose_matrix(np.array([t.x, t.y, t.z]), np.array([q.x, q.y, q.z, q.w]))


def _pose_of(p: Any) -> np.ndarray:
    return pose_matrix(np.array([p.position.x, p.position.y, p.position.z]),
                       np.array([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]))


def _field(msg: Any, *names: str) -> Any:
    """First present attribute; ROS 1 CameraInfo spells ``K``/``D``, ROS 2 ``k``/``d``."""
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    raise AttributeError(names[0])


# --------------------------------------------------------------------------- tf
class TfBuffer:
    """Transforms of ``/tf_static`` and ``/tf`` over time; lookups by nearest previous sample."""

    def __init__(self) -> None:
        self._parent: dict[str, str] = {}
        self._static: dict[str, np.ndarray] = {}
        self._dyn: dict[str, tuple[list[int], list[np.ndarray]]] = defaultdict(lambda: ([], []))
        self._sorted: dict[str, tuple[np.ndarray, list[np.ndarray]]] = {}

    def add(self, tf: Any, static: bool) -> None:
        parent, child = tf.header.frame_id.lstrip("/"), tf.child_frame_id.lstrip("/")
        self._parent[child] = parent
        T = _tf_matrix(tf.transform)
        if static:
            self._static[child] = T
        else:
            times, mats = self._dyn[child]
            times.append(_stamp_ns(tf.header.stamp))
            mats.append(T)
            self._sorted.pop(child, None)

    def _edge(self, child: str, t_ns: int | None) -> np.ndarray | None:
        if child in self._static:
            return self._static[child]
        if child not in self._sorted:
            times, mats = self._dyn[child]
            order = np.argsort(np.asarray(times, dtype=np.int64), kind="stable")
            self._sorted[child] = (np.asarray(times, dtype=np.int64)[order], [mats[i] for i in order])
        times, mats = self._sorted[child]
        if t_ns is None or not len(times):
            return None
        i = int(np.searchsorted(times, t_ns, side="right")) - 1
        return mats[i] if i >= 0 else None

    def _chain(self, frame: str) -> list[str]:
        chain, seen = [frame], {frame}
        while chain[-1] in self._parent:
            p = self._parent[chain[-1]]
            if p in seen:
                break
            chain.append(p)
            seen.add(p)
        return chain

    def knows(self, frame: str) -> bool:
        return frame in self._parent or any(p == frame for p in self._parent.values())

    def dynamic_edges(self, target: str, source: str) -> list[str]:
        """Child frames of the non-static transforms between ``target`` and ``source``."""
        a, b = self._chain(target), self._chain(source)
        common = next((f for f in b if f in a), None)
        if common is None:
            return []
        path = a[: a.index(common)] + b[: b.index(common)]
        return [c for c in path if c not in self._static]

    def first_time(self, child: str) -> int:
        return int(min(self._dyn[child][0]))

    def last_time(self, child: str) -> int:
        return int(max(self._dyn[child][0]))

    def lookup(self, target: str, source: str, t_ns: int | None = None) -> np.ndarray | None:
        """``T_target_source`` (4, 4) at ``t_ns``, or ``None`` when the frames are not connected (yet)."""
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return np.eye(4)
        a, b = self._chain(target), self._chain(source)
        common = next((f for f in b if f in a), None)
        if common is None:
            return None

        def to_common(chain: list[str]) -> np.ndarray | None:
            T = np.eye(4)
            for child in chain[: chain.index(common)]:
                E = self._edge(child, t_ns)
                if E is None:
                    return None
                T = E @ T
            return T

        T_c_t, T_c_s = to_common(a), to_common(b)
        if T_c_t is None or T_c_s is None:
            return None
        return np.linalg.inv(T_c_t) @ T_c_s


# --------------------------------------------------------------------------- pass 1
@dataclass
class _Stream:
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
class _Scan:
    bag: Path                           # the (first) bag, for messages
    parts: list[Path]                   # every file of the recording
    ros2: bool
    streams: dict[str, _Stream]
    tf: TfBuffer
    cameras: list[CameraSpec]
    camera_src: dict[str, CameraMapping]
    first_ns: int
    bag_start_ns: int


def _accept(msgtype: str, allowed: tuple[str, ...], topic: str, what: str, bag: Path) -> None:
    if msgtype not in allowed:
        raise IngestError(
            f"bag {bag}: topic {topic} ({what}) has type {msgtype}; expected {' or '.join(allowed)}"
        )


def _decode_color(msg: Any, msgtype: str, what: str) -> tuple[np.ndarray, str]:
    """-> ((H, W, 3) uint8 RGB, source format: raw | png | jpeg)."""
    if msgtype == T_COMPRESSED:
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise IngestError(f"{what}: CompressedImage ({msg.format!r}) could not be decoded")
        return to_rgb8(img, "bgr", what), ("png" if "png" in msg.format.lower() else "jpeg")
    enc = msg.encoding.lower()
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1, "8uc3": 3}.get(enc)
    if channels is None:
        raise IngestError(f"{what}: colour encoding {msg.encoding!r} not supported (rgb8, bgr8, rgba8, bgra8, mono8)")
    h, w = int(msg.height), int(msg.width)
    rows = np.asarray(msg.data, dtype=np.uint8).reshape(h, int(msg.step))[:, : w * channels]
    img = rows.reshape(h, w, channels) if channels > 1 else rows.reshape(h, w)
    return to_rgb8(img, "bgr" if enc.startswith("bgr") or enc == "8uc3" else "rgb", what), "raw"


def _decode_depth(msg: Any, msgtype: str, what: str) -> np.ndarray:
    """-> (H, W) uint16 millimetres, from 16UC1 (mm) or 32FC1 (m) raw, or a PNG-compressed 16UC1."""
    if msgtype == T_COMPRESSED:
        data = bytes(msg.data)
        if "compresseddepth" in msg.format.lower():
            data = data[12:]  # compressed_depth_image_transport prepends a 12-byte config header
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None or img.dtype != np.uint16 or img.ndim != 2:
            raise IngestError(f"{what}: compressed depth ({msg.format!r}) is not a 16-bit PNG in millimetres")
        return img
    enc = msg.encoding.upper()
    h, w = int(msg.height), int(msg.width)
    order = ">" if msg.is_bigendian else "<"
    if enc in ("16UC1", "MONO16"):
        dt, scale = np.dtype(f"{order}u2"), None
    elif enc == "32FC1":
        dt, scale = np.dtype(f"{order}f4"), 1.0
    else:
        raise IngestError(f"{what}: depth encoding {msg.encoding!r} not supported (16UC1 mm or 32FC1 m)")
    raw = np.asarray(msg.data, dtype=np.uint8).reshape(h, int(msg.step))[:, : w * dt.itemsize]
    arr = np.ascontiguousarray(raw).view(dt).reshape(h, w)
    return arr.astype(np.uint16) if scale is None else depth_m_to_mm(arr)


def _scan(reader: Any, m: RosbagMapping, parts: list[Path]) -> _Scan:
    bag = parts[0]
    topics = reader.topics
    ros2 = bool(reader.is2)
    wanted = m.topics()
    missing = [f"{t} ({what})" for t, what in wanted.items() if t not in topics]
    if missing:
        have = ", ".join(f"{t} [{i.msgtype}]" for t, i in sorted(topics.items())) or "none"
        raise IngestError(f"bag {bag}: mapping {m.source_path or ''} names topic(s) not in the bag: "
                          f"{'; '.join(missing)}. The bag has: {have}")

    def msgtype(t: str) -> str:
        return str(topics[t].msgtype)

    for c in m.cameras:
        _accept(msgtype(c.color), IMAGE_TYPES, c.color, f"camera {c.name!r} colour", bag)
        if c.depth:
            _accept(msgtype(c.depth), IMAGE_TYPES, c.depth, f"camera {c.name!r} depth", bag)
        if c.camera_info:
            _accept(msgtype(c.camera_info), (T_CAMERA_INFO,), c.camera_info, f"camera {c.name!r} camera_info", bag)
    checks = [
        (m.joints_topic, (T_JOINTS,), "joints"),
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

    streams = {t: _Stream(t, msgtype(t), what) for t, what in wanted.items()}
    tf_topics = [t for t in ("/tf_static", "/tf") if t in topics]
    conns = [c for c in reader.connections if c.topic in streams or c.topic in tf_topics]
    image_topics = {c.color for c in m.cameras} | {c.depth for c in m.cameras if c.depth}
    tfbuf = TfBuffer()
    first_image: dict[str, Any] = {}
    infos: dict[str, Any] = {}

    for conn, bag_ns, raw in tqdm(reader.messages(connections=conns), total=sum(c.msgcount for c in conns),
                                  desc=f"scan {bag.name}", unit="msg", disable=None, leave=False):
        topic = conn.topic
        if topic in tf_topics:
            msg = reader.deserialize(raw, conn.msgtype)
            for tf in msg.transforms:
                tfbuf.add(tf, static=topic == "/tf_static")
            if topic not in streams:
                continue
        s = streams[topic]
        value: Any = None
        if topic in image_topics:  # Image and CompressedImage both start with a header
            stamp = _header_stamp_ns(raw, ros2)
            if topic not in first_image:
                first_image[topic] = reader.deserialize(raw, conn.msgtype)
        else:
            msg = reader.deserialize(raw, conn.msgtype)
            # header-less types (Float64, Bool, String) only have the receive time
            stamp = _stamp_ns(msg.header.stamp) if hasattr(msg, "header") else bag_ns
            if conn.msgtype == T_CAMERA_INFO:
                infos.setdefault(topic, msg)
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

    cameras, camera_src = [], {}
    for c in m.cameras:
        where = f"bag {bag}"
        defaults: dict[str, Any] = {}
        info = infos.get(c.camera_info) if c.camera_info else None
        if info is not None:
            model = str(info.distortion_model)
            D = np.asarray(_field(info, "d", "D"), dtype=np.float64)
            # the platform's geometry is plumb_bob (k1, k2, p1, p2, k3); other models would be misread
            if model not in ("plumb_bob", "") and np.any(D != 0) and "D" not in c.calibration:
                raise IngestError(
                    f"{where}: camera {c.name!r}: distortion model {model!r} on {c.camera_info} is not supported "
                    "(plumb_bob only); rectify the images, or give calibration K and D (plumb_bob) in the mapping"
                )
            defaults.update(K=np.asarray(_field(info, "k", "K"), dtype=np.float64).reshape(3, 3),
                            D=np.asarray(_field(info, "d", "D"), dtype=np.float64),
                            width=int(info.width), height=int(info.height))
        frame = c.frame or (info.header.frame_id.lstrip("/") if info is not None and info.header.frame_id else None)
        if "T_world_optical" not in c.calibration and frame:
            T = tfbuf.lookup(m.world_frame, frame, None)
            if T is None and tfbuf.knows(frame):
                raise IngestError(
                    f"{where}: camera {c.name!r}: frame {frame!r} is not connected to {m.world_frame!r} by "
                    "/tf_static; give calibration.T_world_optical in the mapping"
                )
            if T is not None:
                defaults["T_world_optical"] = T
        color_msg = first_image[c.color]
        rgb, src_fmt = _decode_color(color_msg, streams[c.color].msgtype, f"bag {bag}: {c.color}")
        fmt = c.color_format or ("jpeg" if src_fmt == "jpeg" else "png")
        spec = camera_spec_from_dict(c.name, {**c.calibration, "color_format": fmt, "has_depth": bool(c.depth)},
                                     where, **defaults)
        if rgb.shape[:2] != (spec.height, spec.width):
            raise IngestError(f"{where}: camera {c.name!r}: images on {c.color} are {rgb.shape[1]}x{rgb.shape[0]} "
                              f"but the calibration says {spec.width}x{spec.height}")
        if c.depth:
            d = _decode_depth(first_image[c.depth], streams[c.depth].msgtype, f"bag {bag}: {c.depth}")
            if d.shape != (spec.height, spec.width):
                raise IngestError(
                    f"{where}: camera {c.name!r}: depth on {c.depth} is {d.shape[1]}x{d.shape[0]}, colour is "
                    f"{spec.width}x{spec.height}; the platform stores depth registered to colour — register it first"
                )
        cameras.append(spec)
        camera_src[c.name] = c

    first_ns = min(min(s.t_ns) for s in streams.values())
    return _Scan(bag, parts, ros2, streams, tfbuf, cameras, camera_src, first_ns, int(reader.start_time))


# --------------------------------------------------------------------------- episodes
@dataclass
class _Segment:
    start_ns: int
    end_ns: int
    name: str
    task: str
    instruction: str


def _segments(scan: _Scan, m: RosbagMapping, prefix: str) -> list[_Segment]:
    big = np.iinfo(np.int64).max
    e = m.episodes
    if e.split == "whole":
        return [_Segment(0, big, prefix, m.task, m.instruction)]
    if e.split == "ranges":
        return [
            _Segment(scan.first_ns + round(r.start_s * 1e9), scan.first_ns + round(r.end_s * 1e9),
                     r.name or f"{prefix}_{i:03d}", r.task or m.task,
                     m.instruction if r.instruction is None else str(r.instruction))
            for i, r in enumerate(e.ranges)
        ]
    s = scan.streams[e.marker_topic]  # type: ignore[index]
    out: list[_Segment] = []
    open_at: int | None = None
    for t, msg in zip(s.t_ns, s.values, strict=True):
        if s.msgtype == T_BOOL:
            start = bool(msg.data)
        else:
            word = str(msg.data).strip().lower()
            if word not in MARKER_START + MARKER_STOP:
                raise IngestError(f"bag {scan.bag}: marker {e.marker_topic} says {msg.data!r}; "
                                  f"expected one of {MARKER_START + MARKER_STOP}")
            start = word in MARKER_START
        if start and open_at is None:
            open_at = t
        elif not start and open_at is not None:
            out.append(_Segment(open_at, t, "", m.task, m.instruction))
            open_at = None
    if open_at is not None:  # recording stopped before the operator ended the episode
        out.append(_Segment(open_at, big, "", m.task, m.instruction))
    if not out:
        raise IngestError(f"bag {scan.bag}: marker topic {e.marker_topic} never starts an episode "
                          "(Bool true, or String 'start')")
    for i, seg in enumerate(out):
        seg.name = f"{prefix}_{i:03d}"
    return out


@dataclass
class _Plan:
    seg: _Segment
    times_ns: np.ndarray                      # (T,) step clock
    image_sel: dict[str, np.ndarray]          # topic -> (T,) message index per step
    keypoints: np.ndarray                     # (T, 4, 3)
    opening_m: np.ndarray                     # (T,)
    closed: np.ndarray                        # (T,) bool
    ee_pose: np.ndarray | None                # (T, 4, 4)
    action: list[np.ndarray | None]
    joints: list[JointState | None]
    subgoals: list[SubGoal]


def _select(scan: _Scan, topic: str, times: np.ndarray, required: bool, m: RosbagMapping, seg: _Segment) -> np.ndarray:
    s = scan.streams[topic]
    st = s.times()
    sel = nearest_previous(st, times)
    if required:
        age = times - st[np.clip(sel, 0, None)]
        bad = np.flatnonzero((sel < 0) | (age > m.max_staleness_s * 1e9))
        if len(bad):
            k = int(bad[0])
            when = (times[k] - scan.first_ns) / 1e9
            gap = "no message yet" if sel[k] < 0 else f"latest message is {age[k] / 1e9:.3f} s old"
            raise IngestError(
                f"bag {scan.bag}: episode {seg.name}: {topic} ({s.what}) has a gap at {when:.3f} s into the bag "
                f"(step {k}): {gap}, more than max_staleness_s={m.max_staleness_s}; raise max_staleness_s in the "
                "mapping or cut the episode around it"
            )
    return sel


def _to_world(scan: _Scan, m: RosbagMapping, frame: str, t_ns: int, what: str) -> np.ndarray:
    frame = frame.lstrip("/") or m.world_frame
    T = scan.tf.lookup(m.world_frame, frame, t_ns)
    if T is None:
        raise IngestError(f"bag {scan.bag}: {what} is in frame {frame!r}, which tf does not connect to {m.world_frame!r}")
    return T


def _plan(scan: _Scan, m: RosbagMapping, seg: _Segment) -> _Plan:
    ee = m.end_effector
    required = [c.color for c in m.cameras] + [c.depth for c in m.cameras if c.depth]
    required += [t for t in (ee.pose_topic, ee.keypoints_topic, m.gripper.topic) if t]
    starts = [min(scan.streams[t].t_ns) for t in required]
    ends = [max(scan.streams[t].t_ns) for t in required]
    if ee.tf_frame:
        dyn = scan.tf.dynamic_edges(m.world_frame, ee.tf_frame)
        if scan.tf.lookup(m.world_frame, ee.tf_frame, np.iinfo(np.int64).max) is None:
            raise IngestError(f"bag {scan.bag}: end_effector.tf_frame {ee.tf_frame!r} is not connected to "
                              f"{m.world_frame!r} in /tf or /tf_static")
        starts += [scan.tf.first_time(c) for c in dyn]
        ends += [scan.tf.last_time(c) for c in dyn]
    t0, t1 = max([seg.start_ns, *starts]), min([seg.end_ns, *ends])
    times = step_times(t0, t1, m.fps)
    if len(times) == 0:
        raise IngestError(
            f"bag {scan.bag}: episode {seg.name} has no step at which every mapped stream has data "
            f"(streams start by {(max(starts) - scan.first_ns) / 1e9:.3f} s, end by {(min(ends) - scan.first_ns) / 1e9:.3f} s)"
        )
    T = len(times)
    image_sel = {t: _select(scan, t, times, True, m, seg) for t in required if t in
                 {c.color for c in m.cameras} | {c.depth for c in m.cameras if c.depth}}

    def values(topic: str, required: bool) -> list[Any]:
        s = scan.streams[topic]
        sel = _select(scan, topic, times, required, m, seg)
        return [None if i < 0 else s.values[i] for i in sel]

    # gripper opening (m) per step
    opening = np.full(T, np.nan)
    if m.gripper.topic:
        gs = scan.streams[m.gripper.topic]
        for k, msg in enumerate(values(m.gripper.topic, True)):
            if gs.msgtype == T_JOINTS:
                names = list(msg.name)
                if m.gripper.joint not in names:
                    raise IngestError(f"bag {scan.bag}: gripper joint {m.gripper.joint!r} not in {gs.topic} "
                                      f"(joints there: {names})")
                v = float(msg.position[names.index(m.gripper.joint)])
            else:
                v = float(msg.data)
            opening[k] = m.gripper.scale * v + m.gripper.offset

    # end-effector pose per step, in world
    ee_pose = None
    if ee.pose_topic:
        ee_pose = np.stack([_to_world(scan, m, msg.header.frame_id, int(t), "end-effector pose") @ _pose_of(msg.pose)
                            for t, msg in zip(times, values(ee.pose_topic, True), strict=True)])
    elif ee.tf_frame:
        ee_pose = np.stack([scan.tf.lookup(m.world_frame, ee.tf_frame, int(t)) for t in times])

    # keypoints per step: tracked/recorded points, or derived from the pose and opening
    if ee.keypoints_topic:
        kps = []
        for t, msg in zip(times, values(ee.keypoints_topic, True), strict=True):
            if len(msg.poses) != 4:
                raise IngestError(f"bag {scan.bag}: {ee.keypoints_topic} carries {len(msg.poses)} poses; "
                                  "keypoints need exactly 4 (base, left tip, right tip, grasp centre)")
            Tw = _to_world(scan, m, msg.header.frame_id, int(t), "keypoints")
            pts = np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses])
            kps.append(pts @ Tw[:3, :3].T + Tw[:3, 3])
        keypoints = np.stack(kps)
        if not m.gripper.topic:
            opening = np.linalg.norm(keypoints[:, 1] - keypoints[:, 2], axis=1)
        if ee_pose is not None:
            ee_pose = ee_pose @ ee.gripper.T_pose_ee
    else:
        assert ee_pose is not None
        pairs = [ee.gripper.keypoints(ee_pose[k], float(opening[k])) for k in range(T)]
        keypoints = np.stack([p[0] for p in pairs])
        ee_pose = np.stack([p[1] for p in pairs])

    closed = opening < m.gripper.closed_below_m
    if m.gripper.closed_topic:
        for k, msg in enumerate(values(m.gripper.closed_topic, False)):
            if msg is not None:
                closed[k] = bool(msg.data)

    action: list[np.ndarray | None] = [None] * T
    if m.action.derive == "next_ee_pose":
        assert ee_pose is not None
        action = [action_from_pose(ee_pose[min(k + 1, T - 1)], float(opening[min(k + 1, T - 1)])) for k in range(T)]
    elif m.action.topic:
        a_type = scan.streams[m.action.topic].msgtype
        for k, msg in enumerate(values(m.action.topic, False)):
            if msg is None:
                continue
            if a_type == T_POSE:
                Tw = _to_world(scan, m, msg.header.frame_id, int(times[k]), "action pose") @ _pose_of(msg.pose)
                action[k] = action_from_pose(Tw @ ee.gripper.T_pose_ee, float(opening[k]))
            else:
                a = np.asarray(msg.data, dtype=np.float64)
                if a.shape != (10,):
                    raise IngestError(f"bag {scan.bag}: {m.action.topic} carries {a.size} values; the platform's "
                                      "action is 10-D: position (3), 6D rotation (6), gripper opening (1)")
                action[k] = a

    joints: list[JointState | None] = [None] * T
    if m.joints_topic:
        for k, msg in enumerate(values(m.joints_topic, False)):
            if msg is None:
                continue
            names, pos = list(msg.name), np.asarray(msg.position, dtype=np.float64)
            if m.joint_names:
                missing = [n for n in m.joint_names if n not in names]
                if missing:
                    raise IngestError(f"bag {scan.bag}: joints {missing} not in {m.joints_topic} (it has {names})")
                pos = np.array([pos[names.index(n)] for n in m.joint_names])
                names = list(m.joint_names)
            joints[k] = JointState(names=names, position=pos)

    # Sub-goals follow what the operator commanded when the bag has it (the measured gap stalls at
    # the object's width on a grasp), else the measured opening.
    signal = opening
    if m.action.topic and all(a is not None for a in action):
        signal = np.array([a[9] for a in action])  # type: ignore[index]
    subgoals = gripper_subgoals(signal, keypoints, m.gripper.closed_below_m, m.gripper.open_above_m,
                                f"bag {scan.bag}: episode {seg.name}")
    mounted = [c.name for c in scan.cameras if not c.fixed]
    if mounted and ee_pose is None:
        raise IngestError(f"bag {scan.bag}: camera(s) {', '.join(mounted)} are mounted on the gripper (parent_frame: ee), "
                          "so every step needs the end-effector pose; map ee_pose (a pose topic or tf frame)")
    return _Plan(seg, times, image_sel, keypoints, opening, closed, ee_pose, action, joints, subgoals)


# --------------------------------------------------------------------------- pass 2
def _write_episode(reader: Any, scan: _Scan, m: RosbagMapping, plan: _Plan, path: Path, progress: bool) -> None:
    from ghost_logs.log.writer import EpisodeWriter

    seg = plan.seg
    info = EpisodeInfo(
        kind=m.kind, embodiment=m.embodiment, task=seg.task, instruction=seg.instruction, objects=list(m.objects),
        variant=m.variant, source="real", fps=m.fps, operator=m.operator,
        episode_id=episode_id_for("rosbag", *map(source_fingerprint, scan.parts), seg.start_ns, seg.end_ns, m.fps),
        extra={
            "ingested_from": ",".join(map(str, scan.parts)), "ingest_format": "rosbag2" if scan.ros2 else "rosbag1",
            "ingest_mapping": m.source_path, "ingest_time_source": m.time,
            "ingest_segment_s": f"{(plan.times_ns[0] - scan.first_ns) / 1e9:.3f}-{(plan.times_ns[-1] - scan.first_ns) / 1e9:.3f}",
            "subgoals": "gripper",
        },
    )
    # message index -> steps that show it, per image topic
    uses: dict[tuple[str, int], list[int]] = defaultdict(list)
    for topic, sel in plan.image_sel.items():
        for k, i in enumerate(sel):
            uses[(topic, int(i))].append(k)
    last_use = {key: ks[-1] for key, ks in uses.items()}
    # (topic, bag time) -> message indices with that bag time, to recognise messages in a filtered pass
    by_bag: dict[tuple[str, int], list[int]] = defaultdict(list)
    for topic, _ in plan.image_sel.items():
        for i, b in enumerate(scan.streams[topic].bag_ns):
            by_bag[(topic, b)].append(i)
    needed_bag = [scan.streams[t].bag_ns[i] for (t, i) in uses]
    conns = [c for c in reader.connections if c.topic in plan.image_sel]

    kind_of = {c.color: ("color", c.name) for c in m.cameras} | {c.depth: ("depth", c.name) for c in m.cameras if c.depth}
    frames: dict[tuple[str, int], np.ndarray] = {}
    seen: dict[tuple[str, int], int] = defaultdict(int)
    T = len(plan.times_ns)
    next_k = 0
    bar = tqdm(total=T, desc=f"write {path.name.split('.mcap')[0].lstrip('.')}", unit="step",
               disable=None if progress else True, leave=False)
    with EpisodeWriter(path, info, cameras=scan.cameras, start_time_ns=int(plan.times_ns[0])) as w:
        def ready(k: int) -> bool:
            return all((t, int(sel[k])) in frames for t, sel in plan.image_sel.items())

        for conn, bag_ns, raw in reader.messages(connections=conns, start=min(needed_bag), stop=max(needed_bag) + 1):
            key_b = (conn.topic, bag_ns)
            idxs = by_bag.get(key_b)
            if not idxs:
                continue
            i = idxs[min(seen[key_b], len(idxs) - 1)]
            seen[key_b] += 1
            if (conn.topic, i) not in uses:
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            what = f"bag {scan.bag}: {conn.topic}"
            kind, _ = kind_of[conn.topic]
            frames[(conn.topic, i)] = (_decode_color(msg, conn.msgtype, what)[0] if kind == "color"
                                       else _decode_depth(msg, conn.msgtype, what))
            while next_k < T and ready(next_k):
                k = next_k
                color = {kind_of[t][1]: frames[(t, int(sel[k]))] for t, sel in plan.image_sel.items() if kind_of[t][0] == "color"}
                depth = {kind_of[t][1]: frames[(t, int(sel[k]))] for t, sel in plan.image_sel.items() if kind_of[t][0] == "depth"}
                w.write_step(
                    keypoints=plan.keypoints[k], keypoint_source="tracker" if m.kind == "human" else "fk",
                    gripper_opening_m=float(plan.opening_m[k]), gripper_closed=bool(plan.closed[k]),
                    color=color, depth_mm=depth, joints=plan.joints[k], action=plan.action[k],
                    ee_pose=None if plan.ee_pose is None else plan.ee_pose[k], log_time_ns=int(plan.times_ns[k]),
                )
                for t, sel in plan.image_sel.items():
                    key = (t, int(sel[k]))
                    if last_use[key] == k:
                        frames.pop(key, None)
                next_k += 1
                bar.update(1)
        bar.close()
        if next_k != T:
            raise IngestError(f"bag {scan.bag}: episode {seg.name}: only {next_k} of {T} steps could be assembled; "
                              "the bag changed between passes or is truncated")
        for sg in plan.subgoals:
            w.write_subgoal(sg)
        w.outcome = EpisodeOutcome(success=None)


# --------------------------------------------------------------------------- public API
def bag_topics(bag: str | Path) -> list[tuple[str, str, int]]:
    """``[(topic, type, message count), ...]`` of a bag, to write its mapping from."""
    reader = _open_reader([Path(bag)])
    try:
        return [(t, str(i.msgtype), int(i.msgcount)) for t, i in sorted(reader.topics.items())]
    finally:
        reader.close()


def ingest_rosbag(
    bag: str | Path | Sequence[str | Path],
    mapping: str | Path | RosbagMapping,
    workspace: str | Path,
    *,
    task: str | None = None,
    name: str | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> list[Path]:
    """Import one ROS 1 ``.bag`` or ROS 2 bag folder into ``<workspace>/episodes/<name>.mcap``.

    ``bag`` may also be the parts of a split ROS 1 recording (``rosbag record --split``), read as one.

    Returns the written episode paths. Raises :class:`IngestError` — with nothing written — when
    the mapping names a topic the bag lacks, a camera has no calibration, an episode has no data,
    or anything else in the input is unusable.
    """
    parts = [Path(bag)] if isinstance(bag, str | Path) else [Path(b) for b in bag]
    if not parts:
        raise IngestError("no bag given")
    bag = parts[0]
    m = mapping if isinstance(mapping, RosbagMapping) else load_mapping(mapping, task=task)
    if task:
        m.task = task
    prefix = safe_name(name or m.name or (bag.stem if bag.suffix == ".bag" else bag.name))
    out_dir = Path(workspace) / "episodes"
    reader = _open_reader(parts)
    try:
        scan = _scan(reader, m, parts)
        segs = _segments(scan, m, prefix)
        plans = [_plan(scan, m, s) for s in segs]
        batch = OutputBatch(out_dir, overwrite=overwrite)
        batch.check_free([p.seg.name for p in plans])
        with batch:
            for p in plans:
                _write_episode(reader, scan, m, p, batch.reserve(p.seg.name), progress)
    finally:
        reader.close()
    return list(batch.written)
