"""Decoded ROS messages -> the platform's arrays and records, each checked for the shape the format
promises. A malformed message raises :class:`LogFormatError` (the reader adds the file name)."""

from __future__ import annotations

import cv2
import numpy as np

from ghost_logs.errors import LogFormatError
from ghost_logs.geometry import matrix_from_quat_xyzw
from ghost_logs.log import messages as m
from ghost_logs.log.records import NUM_KEYPOINTS, GoalPrediction, JointState, Step, StepOutcome, SubGoal


def points_array(points: list[object]) -> np.ndarray:
    """ROS ``geometry_msgs/Point[]`` -> (N, 3) float64."""
    return np.array([[p.x, p.y, p.z] for p in points], dtype=np.float64).reshape(-1, 3)


def keypoints_of(msg: object) -> tuple[np.ndarray, np.ndarray]:
    """``EndEffectorKeypoints`` -> keypoints (4, 3) m and confidence (4,)."""
    if len(msg.points) != NUM_KEYPOINTS or len(msg.confidence) != NUM_KEYPOINTS:
        raise LogFormatError(f"a keypoints message carries {len(msg.points)} points and {len(msg.confidence)} "
                             f"confidences; the format has {NUM_KEYPOINTS}")
    return points_array(msg.points), np.asarray(msg.confidence, dtype=np.float64)


def action_of(msg: object) -> np.ndarray:
    """``EndEffectorAction`` -> (10,) position, 6D rotation, gripper opening."""
    if len(msg.position_m) != 3 or len(msg.rotation_6d) != 6:
        raise LogFormatError(f"an action message has {len(msg.position_m)} position and {len(msg.rotation_6d)} "
                             "rotation values; the format has 3 and 6")
    return np.concatenate([msg.position_m, msg.rotation_6d, [msg.gripper_opening_m]]).astype(np.float64)


def transform_to_matrix(tf: object) -> np.ndarray:
    T = np.eye(4)
    q = tf.transform.rotation
    T[:3, :3] = matrix_from_quat_xyzw(np.array([q.x, q.y, q.z, q.w]))
    tr = tf.transform.translation
    T[:3, 3] = [tr.x, tr.y, tr.z]
    return T


def _byte_array(data: object) -> np.ndarray:
    """A ``uint8[]`` field as a flat uint8 array, not copied when it is one already (as decoded)."""
    if isinstance(data, np.ndarray) and data.dtype == np.uint8 and data.ndim == 1:
        return data
    return np.frombuffer(bytes(data), np.uint8)


def decode_color(msg: object) -> np.ndarray:
    """CompressedImage -> (H, W, 3) uint8 RGB (the decoder writes RGB: no BGR pass and copy after it)."""
    try:
        rgb = cv2.imdecode(_byte_array(msg.data), cv2.IMREAD_COLOR_RGB)
    except cv2.error:
        rgb = None
    if rgb is None:
        raise LogFormatError(f"a colour image ({msg.format}) at {msg.header.stamp.sec}s could not be decoded")
    return rgb


def decode_depth(msg: object) -> np.ndarray:
    """sensor_msgs/Image 16UC1 -> (H, W) uint16 millimetres."""
    if msg.encoding != "16UC1":
        raise LogFormatError(f"depth image has encoding {msg.encoding!r}; the format requires 16UC1 millimetres")
    dtype = ">u2" if msg.is_bigendian else "<u2"
    data = _byte_array(msg.data)
    if msg.step < msg.width * 2 or data.size != msg.height * msg.step:
        raise LogFormatError(
            f"depth image of {msg.width}x{msg.height} (step {msg.step}) carries {data.size} bytes; it is malformed"
        )
    if msg.step == msg.width * 2:  # no row padding: one copy (and byte swap), straight into the result
        return data.view(dtype).reshape(msg.height, msg.width).astype(np.uint16)
    rows = data.reshape(msg.height, msg.step)
    return rows[:, : msg.width * 2].copy().view(dtype).reshape(msg.height, msg.width).astype(np.uint16)


def subgoal_from_msg(msg: object, t_ns: int) -> SubGoal:
    kp = points_array(msg.keypoints)
    if kp.shape != (NUM_KEYPOINTS, 3):
        raise LogFormatError(f"sub-goal {msg.index} carries {len(kp)} keypoints; the format has {NUM_KEYPOINTS}")
    return SubGoal(index=msg.index, step=msg.step, label=msg.label, keypoints=kp, source=msg.source, log_time_ns=t_ns)


def outcome_from_msg(msg: object, t_ns: int) -> StepOutcome:
    return StepOutcome(subgoal_index=msg.subgoal_index, label=msg.label, step=msg.step, success=msg.success,
                       failure_reason=msg.failure_reason, log_time_ns=t_ns)


def goal_from_msg(msg: object, t_ns: int) -> GoalPrediction:
    w = np.asarray(msg.weights, dtype=np.float64)
    if len(msg.means) != 4 * len(w) or len(msg.sampled) != 4 or len(msg.target) not in (0, 4):
        raise LogFormatError(f"goal prediction at step {msg.step}: {len(msg.means)} means for {len(w)} weights")
    return GoalPrediction(
        step=msg.step, subgoal_index=msg.subgoal_index, weights=w,
        means=points_array(msg.means).reshape(len(w), 4, 3), sampled=points_array(msg.sampled),
        target=points_array(msg.target) if len(msg.target) else None, sigma_m=float(msg.sigma_m),
        nll=float(msg.nll), policy=msg.policy, log_time_ns=t_ns,
    )


def fill_step(step: Step, topic: str, msg: object) -> None:
    """Put one message of ``step``'s log time into the step."""
    parts = topic.split("/")
    if topic.startswith("/cameras/") and topic.endswith("/color/image"):
        step.color[parts[2]] = decode_color(msg)
    elif topic.startswith("/cameras/") and topic.endswith("/depth/image"):
        step.depth_mm[parts[2]] = decode_depth(msg)
    elif topic == m.TOPIC_KEYPOINTS:
        step.keypoints, step.keypoint_confidence = keypoints_of(msg)
        step.keypoint_source = msg.source
        step.gripper_opening_m = float(msg.gripper_opening_m)
        step.gripper_closed = bool(msg.gripper_closed)
    elif topic == m.TOPIC_ACTION:
        step.action = action_of(msg)
    elif topic == m.TOPIC_ACTION_EXPERT:
        step.expert_action = action_of(msg)
    elif topic == m.TOPIC_INTERVENTION:
        step.intervention = bool(msg.data)
    elif topic == m.TOPIC_JOINTS:
        step.joints = JointState(names=list(msg.name), position=np.asarray(msg.position, dtype=np.float64),
                                 velocity=np.asarray(msg.velocity, dtype=np.float64),
                                 effort=np.asarray(msg.effort, dtype=np.float64))
    elif topic == m.TOPIC_TF:
        for tf in msg.transforms:
            if tf.child_frame_id == "ee":
                step.ee_pose = transform_to_matrix(tf)
    elif topic == m.TOPIC_GOAL:
        step.goal_predictions.append(goal_from_msg(msg, step.log_time_ns))
    elif topic == m.TOPIC_EVENTS:
        step.events.append(outcome_from_msg(msg, step.log_time_ns))
