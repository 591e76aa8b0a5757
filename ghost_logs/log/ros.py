"""Builders of the ROS 2 messages the writer logs (headers, points, transforms, camera info, images).

Kept apart from the writer so the writer holds only the episode's life cycle, and so tests and
importers can build a message exactly as the writer does.
"""

from __future__ import annotations

import cv2
import numpy as np

from ghost_logs.errors import WriterError
from ghost_logs.geometry import quat_xyzw_from_matrix
from ghost_logs.log import messages as m
from ghost_logs.log.records import CameraSpec

# Static topics are latched (transient local) so `ros2 bag play` republishes them to late joiners.
LATCHED_QOS = (
    "- history: 1\n  depth: 1\n  reliability: 1\n  durability: 1\n"
    "  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  liveliness: 1\n  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  avoid_ros_namespace_conventions: false\n"
)


def _stamp(t_ns: int) -> object:
    Time = m.typestore().types["builtin_interfaces/msg/Time"]
    return Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def header(t_ns: int, frame_id: str) -> object:
    Header = m.typestore().types["std_msgs/msg/Header"]
    return Header(stamp=_stamp(t_ns), frame_id=frame_id)


def points_msg(points: np.ndarray) -> list[object]:
    Point = m.typestore().types["geometry_msgs/msg/Point"]
    return [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in np.asarray(points).reshape(-1, 3)]


def transform_msg(T: np.ndarray, t_ns: int, parent: str, child: str) -> object:
    ts = m.typestore().types
    x, y, z, w = (float(c) for c in quat_xyzw_from_matrix(T[:3, :3]))
    return ts["geometry_msgs/msg/TransformStamped"](
        header=header(t_ns, parent),
        child_frame_id=child,
        transform=ts["geometry_msgs/msg/Transform"](
            translation=ts["geometry_msgs/msg/Vector3"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
            rotation=ts["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
        ),
    )


def camera_info_msg(cam: CameraSpec, t_ns: int) -> object:
    R = np.eye(3)
    return m.typestore().types[m.T_CAMERA_INFO](
        header=header(t_ns, m.optical_frame(cam.name)),
        height=cam.height, width=cam.width, distortion_model="plumb_bob",
        d=np.asarray(cam.D, dtype=np.float64), k=cam.K.reshape(9).astype(np.float64),
        r=R.reshape(9), p=cam.P.reshape(12).astype(np.float64), binning_x=0, binning_y=0,
        roi=m.typestore().types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )


def encode_color(rgb: np.ndarray, fmt: str, jpeg_quality: int) -> bytes:
    """RGB (H, W, 3) uint8 -> jpeg/png bytes (OpenCV encodes BGR)."""
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    if fmt == "png":
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    else:
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    if not ok:  # pragma: no cover - OpenCV refuses only broken arrays, which validation catches
        raise WriterError(f"could not encode a {rgb.shape} image as {fmt}")
    return buf.tobytes()


