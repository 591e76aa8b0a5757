"""Bag access for the rosbag importer: one reader over ROS 1 / ROS 2 bags, message types, and the
decoding of stamps, poses and images that does not depend on the mapping."""

from __future__ import annotations

import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ghost_logs.errors import IngestError
from ghost_logs.ingest.common import depth_m_to_mm, pose_matrix, to_rgb8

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


def open_reader(bags: Sequence[Path]) -> Any:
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


def header_stamp_ns(raw: bytes | memoryview, ros2: bool) -> int:
    """Capture stamp of a message whose first field is ``std_msgs/Header``, without deserializing.

    Images are the bulk of a bag; reading their stamps from the first bytes keeps the scan cheap.
    ROS 1: ``uint32 seq, uint32 sec, uint32 nsec``; CDR: 4-byte encapsulation, ``int32 sec, uint32 nsec``.
    """
    if ros2:
        endian = "<" if raw[1] == 1 else ">"
        sec, nsec = struct.unpack_from(f"{endian}iI", raw, 4)
    else:
        sec, nsec = struct.unpack_from("<II", raw, 4)
    return int(sec) * 1_000_000_000 + int(nsec)


def stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def tf_matrix(tf: Any) -> np.ndarray:
    t, q = tf.translation, tf.rotation
    return pose_matrix(np.array([t.x, t.y, t.z]), np.array([q.x, q.y, q.z, q.w]))


def pose_of(p: Any) -> np.ndarray:
    return pose_matrix(np.array([p.position.x, p.position.y, p.position.z]),
                       np.array([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]))


def msg_field(msg: Any, *names: str) -> Any:
    """First present attribute; ROS 1 CameraInfo spells ``K``/``D``, ROS 2 ``k``/``d``."""
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    raise AttributeError(names[0])


def decode_color(msg: Any, msgtype: str, what: str) -> tuple[np.ndarray, str]:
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


def decode_depth(msg: Any, msgtype: str, what: str) -> np.ndarray:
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
