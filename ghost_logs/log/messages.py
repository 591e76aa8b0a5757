"""The ROS 2 typestore: standard types plus the platform's own ``ghost_msgs`` from ``msg/*.msg``.

Serialization is the typestore's (CDR); this module only builds and caches it.
"""

from __future__ import annotations

from functools import cache
from importlib import resources

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

GHOST_PACKAGE = "ghost_msgs"
GHOST_TYPES = ("EndEffectorKeypoints", "EndEffectorAction", "SubGoal", "GoalPrediction", "StepOutcome")

# Topic -> ROS 2 type name of every topic the platform writes. Camera topics are per camera.
T_COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
T_IMAGE = "sensor_msgs/msg/Image"
T_CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
T_TF = "tf2_msgs/msg/TFMessage"
T_JOINT_STATE = "sensor_msgs/msg/JointState"
T_STRING = "std_msgs/msg/String"
T_BOOL = "std_msgs/msg/Bool"
T_KEYPOINTS = f"{GHOST_PACKAGE}/msg/EndEffectorKeypoints"
T_ACTION = f"{GHOST_PACKAGE}/msg/EndEffectorAction"
T_SUBGOAL = f"{GHOST_PACKAGE}/msg/SubGoal"
T_GOAL = f"{GHOST_PACKAGE}/msg/GoalPrediction"
T_OUTCOME = f"{GHOST_PACKAGE}/msg/StepOutcome"

TOPIC_TF_STATIC = "/tf_static"
TOPIC_TF = "/tf"
TOPIC_JOINTS = "/joint_states"
TOPIC_KEYPOINTS = "/ee/keypoints"
TOPIC_ACTION = "/action"
# The expert's action at a step whose executed /action was another (DART noise, a relabelled
# rollout): the label a policy learns, while the observations are what was executed.
TOPIC_ACTION_EXPERT = "/action/expert"
# True on the steps a human took over from the policy (a takeover recorded for DAgger).
TOPIC_INTERVENTION = "/intervention"
ACTION_TOPICS = (TOPIC_ACTION, TOPIC_ACTION_EXPERT)
TOPIC_RECOVERY = "/recovery"  # std_msgs/String per step of a recovery: its kind ("miss", "regrasp", ...)
TOPIC_LANGUAGE = "/language"
TOPIC_SUBGOALS = "/subgoals"
TOPIC_GOAL = "/policy/goal"
TOPIC_EVENTS = "/events"


def color_topic(cam: str) -> str:
    return f"/cameras/{cam}/color/image"


def depth_topic(cam: str) -> str:
    return f"/cameras/{cam}/depth/image"


def camera_info_topic(cam: str) -> str:
    return f"/cameras/{cam}/color/camera_info"


def optical_frame(cam: str) -> str:
    return f"{cam}_optical"


def msg_definitions() -> dict[str, str]:
    """``{type name: .msg text}`` of the platform's own message types."""
    folder = resources.files("ghost_logs.log") / "msg"
    return {
        f"{GHOST_PACKAGE}/msg/{name}": (folder / f"{name}.msg").read_text(encoding="utf-8")
        for name in GHOST_TYPES
    }


@cache
def typestore() -> Typestore:
    """ROS 2 Jazzy standard types with ``ghost_msgs`` registered (built once per process)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name, text in msg_definitions().items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


@cache
def schema_text(typename: str) -> bytes:
    """The ``ros2msg`` schema of a type: its definition followed by every dependency."""
    text, _ = typestore().generate_msgdef(typename, ros_version=2)
    return text.encode("utf-8")


def serialize(msg: object, typename: str) -> bytes:
    return bytes(typestore().serialize_cdr(msg, typename))


def deserialize(data: bytes | memoryview, typename: str) -> object:
    return typestore().deserialize_cdr(data, typename)
