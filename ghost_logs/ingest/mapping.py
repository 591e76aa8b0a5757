"""The YAML mapping that tells ``ghost ingest rosbag`` what a bag's topics mean.

One pydantic declaration of the mapping gives its validation (types, ranges, unknown keys),
defaults and error messages with the key path (``cameras.left.colour: unknown key``); see
``docs/ingest.md`` for a full example. Parsing checks the mapping on its own;
:mod:`ghost_logs.ingest.rosbag` then checks it against the bag before writing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PositiveFloat,
    PrivateAttr,
    ValidationError,
    model_validator,
)

from ghost_logs.errors import IngestError
from ghost_logs.ingest.common import (
    GripperKeypointModel,
    load_structured,
    parse_transform,
    require_mapping,
)
from ghost_logs.log.records import KINDS
from ghost_logs.metadata import OutcomeSpec, validation_message
from ghost_logs.robots.fk import ARM_MODELS, VX300S_JOINTS


def _transform(value: object) -> np.ndarray:
    """A 4x4 nested list or ``{translation, quaternion_xyzw}`` -> (4, 4); pydantic adds the key path."""
    if isinstance(value, np.ndarray) and value.shape == (4, 4):
        return value
    try:
        return parse_transform(value, "transform")
    except IngestError as exc:
        raise ValueError(str(exc).removeprefix("transform: ").removeprefix("transform")) from None


Transform = Annotated[Any, BeforeValidator(_transform)]
NonEmpty = Annotated[str, Field(min_length=1)]
Topic = NonEmpty


class _Model(BaseModel):
    # A typo in a mapping must not silently drop a stream: unknown keys are refused.
    # Attribute docstrings become the schema's descriptions (`ghost ingest rosbag --mapping-schema`).
    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True, populate_by_name=True,
                              use_attribute_docstrings=True)


class CameraMapping(_Model):
    color: Topic
    """sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8) or CompressedImage (jpeg, png) topic."""
    depth: Topic | None = None
    """Image 16UC1 (mm) or 32FC1 (m), or compressedDepth PNG, registered to colour."""
    camera_info: Topic | None = None
    """sensor_msgs/CameraInfo topic: K, D, width, height (plumb_bob)."""
    frame: Topic | None = None
    """The tf frame of the optical frame; default: camera_info's frame_id."""
    color_format: Literal["png", "jpeg"] | None = None
    """Default keeps jpeg sources jpeg, raw ones png."""
    calibration: dict[str, Any] = Field(default_factory=dict)
    """Checked with the bag's camera_info."""
    _name: str = PrivateAttr("")
    """The key under ``cameras:``, filled in by the mapping."""

    @property
    def name(self) -> str:
        return self._name


class GripperGeometryMapping(_Model):
    finger_length_m: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None
    """Gripper base keypoint to fingertip, m (default: the ALOHA ViperX gripper)."""
    grasp_center_back_m: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None
    """How far the grasp centre sits behind the fingertips, m."""
    T_pose_ee: Transform = Field(default_factory=lambda: np.eye(4))
    """The recorded pose's frame -> the platform's gripper frame ee (4x4 or translation + quaternion)."""

    def model(self) -> GripperKeypointModel:
        return GripperKeypointModel(self.finger_length_m, self.grasp_center_back_m, self.T_pose_ee)


class EndEffectorMapping(_Model):
    pose_topic: Topic | None = None
    """geometry_msgs/PoseStamped."""
    tf_frame: Topic | None = None
    """world -> tf_frame looked up in /tf and /tf_static."""
    keypoints_topic: Topic | None = None
    """geometry_msgs/PoseArray of 4 poses (positions used)."""
    fk: Literal[ARM_MODELS] | None = None  # type: ignore[valid-type]
    """Joint states -> pose by the arm model."""
    T_world_base: Transform | None = None
    """Where the arm's base stands in the world (with fk)."""
    gripper_geometry: GripperGeometryMapping = Field(default_factory=GripperGeometryMapping)
    """How the 4 keypoints follow from the pose and the opening."""

    @property
    def gripper(self) -> GripperKeypointModel:
        return self.gripper_geometry.model()

    @model_validator(mode="after")
    def _one_pose_source(self) -> EndEffectorMapping:
        given = [k for k in ("pose_topic", "tf_frame", "fk") if getattr(self, k)]
        if len(given) > 1:
            raise ValueError(f"give one pose source, not {' and '.join(given)}")
        if not (given or self.keypoints_topic):
            raise ValueError("keypoints need a source; give pose_topic (PoseStamped), tf_frame (a frame in /tf), "
                             "fk: vx300s (joint states through the arm model) or keypoints_topic (PoseArray of 4 points)")
        if self.T_world_base is not None and not self.fk:
            raise ValueError("T_world_base places the arm model; it needs fk: vx300s")
        return self


class JointsMapping(_Model):
    topic: Topic | None = None
    """sensor_msgs/JointState topic."""
    names: list[Annotated[str, Field(min_length=1)]] | None = None
    """Joints to keep, in this order; with fk the first six are the arm's, waist to wrist_rotate."""


class GripperMapping(_Model):
    topic: Topic | None = None
    """std_msgs/Float32|Float64 or sensor_msgs/JointState."""
    joint: Topic | None = None
    """Joint name when topic is a JointState."""
    scale: Annotated[float, Field(allow_inf_nan=False)] = 1.0
    """opening_m = scale * value + offset."""
    offset: Annotated[float, Field(allow_inf_nan=False)] = 0.0
    closed_below_m: Annotated[float, Field(allow_inf_nan=False)] = 0.01
    """Closed below this opening, m (and the sub-goal close threshold)."""
    open_above_m: Annotated[float, Field(allow_inf_nan=False)] | None = None
    """Re-opened above (default +5 mm)."""
    closed_topic: Topic | None = None
    """std_msgs/Bool, overrides the threshold when given."""

    @model_validator(mode="after")
    def _hysteresis(self) -> GripperMapping:
        if self.open_above_m is not None and self.open_above_m <= self.closed_below_m:
            raise ValueError(f"open_above_m ({self.open_above_m}) must be above closed_below_m ({self.closed_below_m})")
        return self


class ActionMapping(_Model):
    topic: Topic | None = None
    """std_msgs/Float64MultiArray (10 values) or PoseStamped."""
    derive: Literal["next_ee_pose"] | None = Field(None, alias="from")
    """The next step's pose and opening."""

    @model_validator(mode="after")
    def _one_source(self) -> ActionMapping:
        if self.topic and self.derive:
            raise ValueError("give either topic or from, not both")
        return self


class RangeMapping(_Model):
    start_s: Annotated[float, Field(allow_inf_nan=False)]
    """Seconds from the bag's first message."""
    end_s: Annotated[float, Field(allow_inf_nan=False)]
    name: Topic | None = None
    task: Topic | None = None
    instruction: str | None = None
    outcome: OutcomeSpec | None = None
    """Overrides the mapping's outcome for this range."""

    @model_validator(mode="after")
    def _ordered(self) -> RangeMapping:
        if self.end_s <= self.start_s:
            raise ValueError(f"end_s ({self.end_s}) must be after start_s ({self.start_s})")
        return self


class EpisodesMapping(_Model):
    split: Literal["whole", "marker", "ranges"] = "whole"
    """One episode per bag, cut at a marker topic, or by time ranges."""
    marker_topic: Topic | None = None
    """std_msgs/Bool (true starts, false ends) or String start/stop."""
    ranges: list[RangeMapping] = Field(default_factory=list)

    @model_validator(mode="after")
    def _complete(self) -> EpisodesMapping:
        if self.split == "marker" and not self.marker_topic:
            raise ValueError("split: marker needs marker_topic (std_msgs/Bool or std_msgs/String)")
        if self.split == "ranges" and not self.ranges:
            raise ValueError("split: ranges needs a list of ranges: [{start_s: 0, end_s: 12.5}]")
        return self


class RosbagMapping(_Model):
    task: NonEmpty
    """The task of the episodes, e.g. mug-in-bin (--task overrides)."""
    cameras: Annotated[dict[str, CameraMapping], Field(min_length=1)]
    """Camera name -> its topics and calibration; at least one."""
    instruction: str = ""
    """The language instruction."""
    kind: Literal[KINDS] = "teleop"  # type: ignore[valid-type]
    embodiment: NonEmpty = "aloha-right"
    operator: str = ""
    objects: list[str] = Field(default_factory=list)
    variant: str = ""
    fps: PositiveFloat = 15.0
    """Output step clock, Hz."""
    time: Literal["header", "bag"] = "header"
    """Which clock places messages on the step clock: header.stamp (capture) or the bag's receive time."""
    max_staleness_s: PositiveFloat = 0.5
    """Refuse a step whose camera, pose or gripper message is older than this."""
    world_frame: NonEmpty = "world"
    """The tf frame that is the platform's world (table frame)."""
    name: NonEmpty | None = None
    """Output name (prefix when cut into several episodes); default: the bag's name."""
    joints: JointsMapping = Field(default_factory=JointsMapping)
    end_effector: EndEffectorMapping = Field(default_factory=EndEffectorMapping)
    gripper: GripperMapping = Field(default_factory=GripperMapping)
    action: ActionMapping = Field(default_factory=ActionMapping)
    episodes: EpisodesMapping = Field(default_factory=EpisodesMapping)
    outcome: OutcomeSpec | None = None
    """How the recorded episodes ended, when the operator knows."""
    _source_path: str = PrivateAttr("")
    """The file it was read from (not a key of the mapping)."""

    @property
    def source_path(self) -> str:
        return self._source_path

    @source_path.setter
    def source_path(self, value: str) -> None:
        self._source_path = value

    @model_validator(mode="before")
    @classmethod
    def _strip(cls, data: Any) -> Any:
        if isinstance(data, dict) and isinstance(data.get("world_frame"), str):
            data = {**data, "world_frame": data["world_frame"].lstrip("/")}
        return data

    @model_validator(mode="after")
    def _consistent(self) -> RosbagMapping:
        for name, cam in self.cameras.items():
            cam._name = str(name)
        ee = self.end_effector
        if not self.gripper.topic and not ee.keypoints_topic:
            raise ValueError("gripper: a gripper opening is needed to place the fingertip keypoints from a pose; "
                             "map gripper.topic (Float32/Float64 or JointState with gripper.joint)")
        if self.action.derive and not (ee.pose_topic or ee.tf_frame or ee.fk):
            raise ValueError("action: from: next_ee_pose needs end_effector.pose_topic, tf_frame or fk")
        if ee.fk and not self.joints.topic:
            raise ValueError(f"end_effector: fk: {ee.fk} computes the pose from joint states; map joints.topic")
        if ee.fk and (not self.joints.names or len(self.joints.names) < len(VX300S_JOINTS)):
            raise ValueError(f"joints: fk: {ee.fk} needs joints.names, starting with the arm's "
                             f"{len(VX300S_JOINTS)} joints in the order {', '.join(VX300S_JOINTS)}")
        return self

    @property
    def joints_topic(self) -> str | None:
        return self.joints.topic

    @property
    def joint_names(self) -> list[str] | None:
        return self.joints.names

    def topics(self) -> dict[str, str]:
        """``{topic: what it is for}`` of every topic the mapping names."""
        out: dict[str, str] = {}
        for c in self.cameras.values():
            out[c.color] = f"camera {c.name!r} colour"
            if c.depth:
                out[c.depth] = f"camera {c.name!r} depth"
            if c.camera_info:
                out[c.camera_info] = f"camera {c.name!r} camera_info"
        for topic, what in (
            (self.joints.topic, "joints"), (self.end_effector.pose_topic, "end-effector pose"),
            (self.end_effector.keypoints_topic, "keypoints"), (self.gripper.topic, "gripper"),
            (self.gripper.closed_topic, "gripper closed state"), (self.action.topic, "action"),
            (self.episodes.marker_topic, "episode marker"),
        ):
            if topic:
                out.setdefault(topic, what)
        return out


def mapping_schema() -> dict[str, Any]:
    """The mapping's JSON Schema (keys, types, defaults, descriptions), from the same declaration
    that validates it; editors with a YAML language server check a mapping against it."""
    return RosbagMapping.model_json_schema()


def parse_mapping(data: object, where: str = "mapping", *, task: str | None = None) -> RosbagMapping:
    """Build a :class:`RosbagMapping` from parsed YAML; ``task`` (e.g. from ``--task``) overrides."""
    d = require_mapping(data, where)
    if task:
        d["task"] = task
    if not d.get("task"):
        raise IngestError(f"{where}: no 'task' given (e.g. task: mug-in-bin), and none passed with --task")
    try:
        return RosbagMapping.model_validate(d)
    except ValidationError as exc:
        raise IngestError(validation_message(exc, where)) from None


def load_mapping(path: str | Path, *, task: str | None = None) -> RosbagMapping:
    path = Path(path)
    m = parse_mapping(load_structured(path, "mapping"), f"mapping {path}", task=task)
    m.source_path = str(path)
    return m
