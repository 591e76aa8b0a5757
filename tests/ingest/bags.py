"""Real ROS 1 / ROS 2 bags for the ingest tests, written with rosbags' own writers.

The scene: one camera "left" (32x24) at 30 Hz whose colour frame ``i`` has red = ``i`` and depth
``500 + 3 * i`` mm everywhere except a few pixel-varying values, so a test can read back which
source frame each step shows and check depth exactly. The end-effector moves along x at 100 Hz
(PoseStamped in world, and the same pose as tf ``base -> ee_link``); the gripper opening is a
std_msgs/Float64 that closes halfway through.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ghost_logs.geometry import keypoints_from_gripper_pose

W, H = 32, 24
CAM_HZ = 30.0
POSE_HZ = 100.0
T0_NS = 1_700_000_000_000_000_000  # an ordinary wall-clock capture time
K = np.array([[28.0, 0.0, 15.5], [0.0, 28.0, 11.5], [0.0, 0.0, 1.0]])
D = np.array([0.01, -0.002, 0.0005, 0.0, 0.0])
# world -> base (static), base -> left_optical (static): the camera's T_world_optical is their product
T_WORLD_BASE = np.array([[1, 0, 0, 0.1], [0, 1, 0, -0.2], [0, 0, 1, 0.0], [0, 0, 0, 1.0]])
T_BASE_OPTICAL = np.array([[1, 0, 0, 0.0], [0, -1, 0, 0.3], [0, 0, -1, 0.8], [0, 0, 0, 1.0]])


def frame_time_ns(i: int) -> int:
    return T0_NS + round(i * 1e9 / CAM_HZ)


def pose_time_ns(j: int) -> int:
    return T0_NS + round(j * 1e9 / POSE_HZ)


def ee_position(j: int) -> np.ndarray:
    """World position (m) of pose sample ``j``."""
    return np.array([0.2 + 0.001 * j, 0.05, 0.15])


ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")


def arm_q(j: int) -> np.ndarray:
    """ViperX joint angles (rad) of pose sample ``j``: every joint moving, within its limits."""
    return np.array([0.3, -0.6, 0.9, 0.2, -0.4, 0.5]) + 0.004 * j * np.array([1, 0.5, -0.5, 1, 0.7, -1])


def opening_m(j: int, n: int) -> float:
    return 0.08 if j < n // 2 else 0.02


def depth_frame(i: int) -> np.ndarray:
    d = np.full((H, W), 500 + 3 * i, dtype=np.uint16)
    d[0, :] = np.arange(W, dtype=np.uint16) * 7 + 1000  # pixel-varying row: a transposed image would show
    d[1, 0] = 0                                           # no return
    return d


def color_frame(i: int) -> np.ndarray:
    rgb = np.zeros((H, W, 3), dtype=np.uint8)
    rgb[..., 0] = i % 256
    rgb[..., 1] = 200
    rgb[:, : W // 2, 2] = 50
    return rgb


@dataclass
class BagSpec:
    duration_s: float = 1.0
    ros2: bool = True
    color: str = "raw"          # raw (rgb8 Image) | png (CompressedImage)
    depth: str = "16UC1"        # 16UC1 | 32FC1
    camera_info: bool = True
    tf_static: bool = True
    marker: list[tuple[float, bool]] | None = None   # (time s, Bool) episode marker messages
    corrupt_frame: int | None = None                 # CompressedImage frame with garbage bytes
    drop_frames: tuple[int, ...] = ()                # colour frames the camera "dropped"
    bag_latency_ns: int = 4_000_000                  # receive time = capture time + latency
    storage: str = "sqlite3"                         # ROS 2 storage plugin: sqlite3 | mcap
    jitter_ns: int = 0                               # extra random receive delay, up to this (seeded)
    window_s: tuple[float, float] | None = None      # keep only messages received in [a, b) s: a split part
    distortion_model: str = "plumb_bob"
    arm_joints: bool = False                         # /joint_states: the six ViperX joints + gripper


def _time(store, t_ns: int):
    Time = store.types["builtin_interfaces/msg/Time"]
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def _header(store, t_ns: int, frame: str, ros2: bool):
    Header = store.types["std_msgs/msg/Header"]
    if ros2:
        return Header(stamp=_time(store, t_ns), frame_id=frame)
    return Header(seq=0, stamp=_time(store, t_ns), frame_id=frame)


def _quat(R: np.ndarray) -> tuple[float, float, float, float]:
    # R is diagonal +-1 or identity in these tests; a general formula keeps the helper honest
    w = np.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = np.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2
    y = np.sqrt(max(0.0, 1 - R[0, 0] + R[1, 1] - R[2, 2])) / 2
    z = np.sqrt(max(0.0, 1 - R[0, 0] - R[1, 1] + R[2, 2])) / 2
    x = np.copysign(x, R[2, 1] - R[1, 2])
    y = np.copysign(y, R[0, 2] - R[2, 0])
    z = np.copysign(z, R[1, 0] - R[0, 1])
    return float(x), float(y), float(z), float(w)


def _tf(store, T: np.ndarray, t_ns: int, parent: str, child: str, ros2: bool):
    ty = store.types
    x, y, z, w = _quat(T[:3, :3])
    return ty["geometry_msgs/msg/TransformStamped"](
        header=_header(store, t_ns, parent, ros2), child_frame_id=child,
        transform=ty["geometry_msgs/msg/Transform"](
            translation=ty["geometry_msgs/msg/Vector3"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
            rotation=ty["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
        ),
    )


def write_bag(path: Path, spec: BagSpec) -> Path:
    """Write the scene to ``path`` (``.bag`` file for ROS 1, a folder for ROS 2); returns ``path``."""
    ros2 = spec.ros2
    store = get_typestore(Stores.ROS2_JAZZY if ros2 else Stores.ROS1_NOETIC)
    if not ros2:  # the Noetic store lacks tf2_msgs; its definition is one line
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    ty = store.types
    ser = store.serialize_cdr if ros2 else store.serialize_ros1
    n_frames = int(spec.duration_s * CAM_HZ)
    n_poses = int(spec.duration_s * POSE_HZ)
    msgs: list[tuple[str, str, int, object]] = []  # topic, type, bag time, message

    rng = np.random.default_rng(7)

    def add(topic: str, typ: str, t_ns: int, msg: object, latency: bool = True) -> None:
        delay = spec.bag_latency_ns + (int(rng.integers(0, spec.jitter_ns + 1)) if spec.jitter_ns else 0)
        msgs.append((topic, typ, t_ns + (delay if latency else 0), msg))

    for i in range(n_frames):
        t = frame_time_ns(i)
        hdr = _header(store, t, "left_optical_frame", ros2)
        rgb = color_frame(i)
        if i in spec.drop_frames:
            pass
        elif spec.color == "raw":
            add("/left/color", "sensor_msgs/msg/Image", t, ty["sensor_msgs/msg/Image"](
                header=hdr, height=H, width=W, encoding="rgb8", is_bigendian=0, step=W * 3,
                data=rgb.reshape(-1)))
        else:
            ok, buf = cv2.imencode(".png", rgb[:, :, ::-1])
            data = np.frombuffer(b"garbage!" * 10, np.uint8) if i == spec.corrupt_frame else buf.reshape(-1)
            add("/left/color", "sensor_msgs/msg/CompressedImage", t,
                ty["sensor_msgs/msg/CompressedImage"](header=hdr, format="png", data=data))
        d = depth_frame(i)
        if spec.depth == "16UC1":
            data = d.astype("<u2").view(np.uint8).reshape(-1)
            add("/left/depth", "sensor_msgs/msg/Image", t, ty["sensor_msgs/msg/Image"](
                header=hdr, height=H, width=W, encoding="16UC1", is_bigendian=0, step=W * 2, data=data))
        else:
            m = d.astype(np.float32) / np.float32(1000.0)
            m[d == 0] = np.nan
            data = m.astype("<f4").view(np.uint8).reshape(-1)
            add("/left/depth", "sensor_msgs/msg/Image", t, ty["sensor_msgs/msg/Image"](
                header=hdr, height=H, width=W, encoding="32FC1", is_bigendian=0, step=W * 4, data=data))
        if spec.camera_info and i % 10 == 0:
            r = np.eye(3).reshape(-1)
            p = np.hstack([K, np.zeros((3, 1))]).reshape(-1)
            kw = dict(k=K.reshape(-1), d=D, r=r, p=p) if ros2 else dict(K=K.reshape(-1), D=D, R=r, P=p)
            add("/left/camera_info", "sensor_msgs/msg/CameraInfo", t, ty["sensor_msgs/msg/CameraInfo"](
                header=hdr, height=H, width=W, distortion_model=spec.distortion_model, binning_x=0, binning_y=0,
                roi=ty["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
                **kw))
    for j in range(n_poses):
        t = pose_time_ns(j)
        p = ee_position(j)
        add("/ee_pose", "geometry_msgs/msg/PoseStamped", t, ty["geometry_msgs/msg/PoseStamped"](
            header=_header(store, t, "world", ros2),
            pose=ty["geometry_msgs/msg/Pose"](
                position=ty["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
                orientation=ty["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))))
        T_base_ee = np.linalg.inv(T_WORLD_BASE) @ np.block([[np.eye(3), p[:, None]], [np.zeros((1, 3)), 1]])
        add("/tf", "tf2_msgs/msg/TFMessage", t, ty["tf2_msgs/msg/TFMessage"](
            transforms=[_tf(store, T_base_ee, t, "base", "ee_link", ros2)]))
        # the same gripper as 4 keypoints in the base frame, as an external tracker would publish them
        kp_world = keypoints_from_gripper_pose(np.block([[np.eye(3), p[:, None]], [np.zeros((1, 3)), 1]]),
                                               opening_m(j, n_poses))
        kp_base = kp_world @ np.linalg.inv(T_WORLD_BASE)[:3, :3].T + np.linalg.inv(T_WORLD_BASE)[:3, 3]
        add("/ee_keypoints", "geometry_msgs/msg/PoseArray", t, ty["geometry_msgs/msg/PoseArray"](
            header=_header(store, t, "base", ros2), poses=[ty["geometry_msgs/msg/Pose"](
                position=ty["geometry_msgs/msg/Point"](x=float(q[0]), y=float(q[1]), z=float(q[2])),
                orientation=ty["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)) for q in kp_base]))
        add("/gripper", "std_msgs/msg/Float64", t, ty["std_msgs/msg/Float64"](data=opening_m(j, n_poses)))
        names, pos = (["waist", "shoulder", "gripper"], [0.01 * j, -0.5]) if not spec.arm_joints else (
            [*ARM_JOINTS[::-1], "gripper"], list(arm_q(j)[::-1]))  # reversed: the mapping's names pick the order
        add("/joint_states", "sensor_msgs/msg/JointState", t, ty["sensor_msgs/msg/JointState"](
            header=_header(store, t, "", ros2), name=names,
            position=np.array([*pos, opening_m(j, n_poses)]), velocity=np.zeros(0), effort=np.zeros(0)))
    if spec.tf_static:
        add("/tf_static", "tf2_msgs/msg/TFMessage", T0_NS - 1_000_000, ty["tf2_msgs/msg/TFMessage"](transforms=[
            _tf(store, T_WORLD_BASE, T0_NS, "world", "base", ros2),
            _tf(store, T_BASE_OPTICAL, T0_NS, "base", "left_optical_frame", ros2)]), latency=False)
    for t_s, flag in spec.marker or []:
        add("/episode", "std_msgs/msg/Bool", T0_NS + round(t_s * 1e9), ty["std_msgs/msg/Bool"](data=flag), latency=False)

    msgs.sort(key=lambda x: x[2])
    if spec.window_s is not None:
        a, b = spec.window_s
        msgs = [x for x in msgs if a <= (x[2] - T0_NS) / 1e9 < b]
    if ros2:
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        plugin = StoragePlugin.MCAP if spec.storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    else:
        from rosbags.rosbag1 import Writer as Writer1

        writer = Writer1(path)
    with writer:
        conns = {}
        for topic, typ, _, _ in msgs:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, typ, typestore=store)
        for topic, typ, t, msg in msgs:
            writer.write(conns[topic], t, ser(msg, typ))
    return path


def mapping_dict(**over: object) -> dict:
    """The mapping for :func:`write_bag`'s scene; keyword arguments replace top-level entries."""
    m: dict = {
        "task": "mug-in-bin",
        "instruction": "put the mug in the bin",
        "operator": "tester",
        "fps": 15,
        "cameras": {"left": {"color": "/left/color", "depth": "/left/depth", "camera_info": "/left/camera_info"}},
        "joints": {"topic": "/joint_states", "names": ["waist", "shoulder"]},
        "end_effector": {"pose_topic": "/ee_pose"},
        "gripper": {"topic": "/joint_states", "joint": "gripper", "closed_below_m": 0.05},
        "action": {"from": "next_ee_pose"},
    }
    m.update(over)
    return m
