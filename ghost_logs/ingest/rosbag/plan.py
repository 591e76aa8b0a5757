"""Episodes of a scanned bag and their per-step plan: the step clock, which message every stream
shows at each step, and the keypoints, gripper, pose, action, joints and sub-goals of each step.

Messages are put on a fixed step clock at the mapping's ``fps`` by *nearest previous* message:
step ``k`` at ``t0 + k / fps`` shows, for every stream, the latest message captured at or before
that time — what a policy running at that rate would have seen.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ghost_logs.errors import IngestError
from ghost_logs.ingest.common import action_from_pose, gripper_subgoals, nearest_previous, step_times
from ghost_logs.ingest.mapping import RangeMapping, RosbagMapping
from ghost_logs.ingest.rosbag.bag import T_BOOL, T_JOINTS, T_POSE, pose_of
from ghost_logs.ingest.rosbag.scan import Scan
from ghost_logs.log.records import EpisodeOutcome, JointState, SubGoal

MARKER_START = ("start", "begin", "started")
MARKER_STOP = ("stop", "end", "ended", "done")
_END = np.iinfo(np.int64).max


@dataclass
class Segment:
    start_ns: int
    end_ns: int
    name: str
    task: str
    instruction: str
    outcome: EpisodeOutcome


def _outcome(m: RosbagMapping, r: RangeMapping | None = None) -> EpisodeOutcome:
    spec = r.outcome if r is not None and r.outcome is not None else m.outcome
    return EpisodeOutcome() if spec is None else spec.to_outcome()


def segments(scan: Scan, m: RosbagMapping, prefix: str) -> list[Segment]:
    """The episodes the mapping cuts the bag into: whole, by time ranges, or by a marker topic."""
    e = m.episodes
    if e.split == "whole":
        return [Segment(0, _END, prefix, m.task, m.instruction, _outcome(m))]
    if e.split == "ranges":
        return [
            Segment(scan.first_ns + round(r.start_s * 1e9), scan.first_ns + round(r.end_s * 1e9),
                    r.name or f"{prefix}_{i:03d}", r.task or m.task,
                    m.instruction if r.instruction is None else str(r.instruction), _outcome(m, r))
            for i, r in enumerate(e.ranges)
        ]
    s = scan.streams[e.marker_topic]  # type: ignore[index]
    out: list[Segment] = []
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
            out.append(Segment(open_at, t, "", m.task, m.instruction, _outcome(m)))
            open_at = None
    if open_at is not None:  # recording stopped before the operator ended the episode
        out.append(Segment(open_at, _END, "", m.task, m.instruction, _outcome(m)))
    if not out:
        raise IngestError(f"bag {scan.bag}: marker topic {e.marker_topic} never starts an episode "
                          "(Bool true, or String 'start')")
    for i, seg in enumerate(out):
        seg.name = f"{prefix}_{i:03d}"
    return out


@dataclass
class Plan:
    seg: Segment
    times_ns: np.ndarray                      # (T,) step clock
    image_sel: dict[str, np.ndarray]          # topic -> (T,) message index per step
    keypoints: np.ndarray                     # (T, 4, 3)
    opening_m: np.ndarray                     # (T,)
    closed: np.ndarray                        # (T,) bool
    ee_pose: np.ndarray | None                # (T, 4, 4)
    action: list[np.ndarray | None]
    joints: list[JointState | None]
    subgoals: list[SubGoal]


class _Steps:
    """The step clock of one segment and the message each stream shows at each step."""

    def __init__(self, scan: Scan, m: RosbagMapping, seg: Segment) -> None:
        self.scan, self.m, self.seg = scan, m, seg
        self.times = self._clock()
        self.T = len(self.times)

    def _required(self) -> list[str]:
        m, ee = self.m, self.m.end_effector
        topics = [c.color for c in m.cameras.values()] + [c.depth for c in m.cameras.values() if c.depth]
        topics += [t for t in (ee.pose_topic, ee.keypoints_topic, m.gripper.topic) if t]
        if ee.fk and m.joints.topic:
            topics.append(m.joints.topic)
        return topics

    def _clock(self) -> np.ndarray:
        """Steps where every required stream has data: from the latest start to the earliest end."""
        scan, m, seg, ee = self.scan, self.m, self.seg, self.m.end_effector
        required = self._required()
        starts = [min(scan.streams[t].t_ns) for t in required]
        ends = [max(scan.streams[t].t_ns) for t in required]
        if ee.tf_frame:
            if scan.tf.lookup(m.world_frame, ee.tf_frame, _END) is None:
                raise IngestError(f"bag {scan.bag}: end_effector.tf_frame {ee.tf_frame!r} is not connected to "
                                  f"{m.world_frame!r} in /tf or /tf_static")
            dyn = scan.tf.dynamic_edges(m.world_frame, ee.tf_frame)
            starts += [scan.tf.first_time(c) for c in dyn]
            ends += [scan.tf.last_time(c) for c in dyn]
        times = step_times(max([seg.start_ns, *starts]), min([seg.end_ns, *ends]), m.fps)
        if len(times) == 0:
            raise IngestError(
                f"bag {scan.bag}: episode {seg.name} has no step at which every mapped stream has data "
                f"(streams start by {(max(starts) - scan.first_ns) / 1e9:.3f} s, end by "
                f"{(min(ends) - scan.first_ns) / 1e9:.3f} s)"
            )
        return times

    def select(self, topic: str, required: bool) -> np.ndarray:
        """(T,) index of the message of ``topic`` each step shows (-1: none yet); gaps refused if required."""
        scan, m, times = self.scan, self.m, self.times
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
                    f"bag {scan.bag}: episode {self.seg.name}: {topic} ({s.what}) has a gap at {when:.3f} s into "
                    f"the bag (step {k}): {gap}, more than max_staleness_s={m.max_staleness_s}; raise "
                    "max_staleness_s in the mapping or cut the episode around it"
                )
        return sel

    def values(self, topic: str, required: bool) -> list[Any]:
        s = self.scan.streams[topic]
        return [None if i < 0 else s.values[i] for i in self.select(topic, required)]

    def to_world(self, frame: str, t_ns: int, what: str) -> np.ndarray:
        frame = frame.lstrip("/") or self.m.world_frame
        T = self.scan.tf.lookup(self.m.world_frame, frame, t_ns)
        if T is None:
            raise IngestError(f"bag {self.scan.bag}: {what} is in frame {frame!r}, which tf does not connect to "
                              f"{self.m.world_frame!r}")
        return T


def _joint_positions(msg: Any, wanted: list[str], where: str) -> np.ndarray:
    names = list(msg.name)
    missing = [n for n in wanted if n not in names]
    if missing:
        raise IngestError(f"{where}: joints {missing} not in the message (it has {names})")
    pos = np.asarray(msg.position, dtype=np.float64)
    return np.array([pos[names.index(n)] for n in wanted])


def _opening(st: _Steps) -> np.ndarray:
    """Gripper opening (m) per step, ``scale * value + offset``; NaN without a gripper topic."""
    m, scan = st.m, st.scan
    opening = np.full(st.T, np.nan)
    if not m.gripper.topic:
        return opening
    gs = scan.streams[m.gripper.topic]
    for k, msg in enumerate(st.values(m.gripper.topic, True)):
        if gs.msgtype == T_JOINTS:
            v = float(_joint_positions(msg, [m.gripper.joint], f"bag {scan.bag}: gripper {gs.topic}")[0])
        else:
            v = float(msg.data)
        opening[k] = m.gripper.scale * v + m.gripper.offset
    return opening


def _ee_poses(st: _Steps) -> np.ndarray | None:
    """Recorded pose per step in world (4, 4): a pose topic, a tf frame, or joints through the arm model."""
    m, ee = st.m, st.m.end_effector
    if ee.pose_topic:
        return np.stack([st.to_world(msg.header.frame_id, int(t), "end-effector pose") @ pose_of(msg.pose)
                         for t, msg in zip(st.times, st.values(ee.pose_topic, True), strict=True)])
    if ee.tf_frame:
        return np.stack([st.scan.tf.lookup(m.world_frame, ee.tf_frame, int(t)) for t in st.times])
    if ee.fk:
        from ghost_logs.robots import arm_fk

        fk = arm_fk(ee.fk, ee.T_world_base)
        names = list(m.joints.names or [])[: len(fk.joint_names)]
        where = f"bag {st.scan.bag}: joints {m.joints.topic}"
        q = np.stack([_joint_positions(msg, names, where) for msg in st.values(m.joints.topic, True)])  # type: ignore[arg-type]
        return fk(q)
    return None


def _keypoints(st: _Steps, opening: np.ndarray, ee_pose: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(keypoints (T, 4, 3), opening (T,), T_world_ee (T, 4, 4) or None): tracked, or from pose and opening."""
    ee, scan = st.m.end_effector, st.scan
    if ee.keypoints_topic:
        kps = []
        for t, msg in zip(st.times, st.values(ee.keypoints_topic, True), strict=True):
            if len(msg.poses) != 4:
                raise IngestError(f"bag {scan.bag}: {ee.keypoints_topic} carries {len(msg.poses)} poses; "
                                  "keypoints need exactly 4 (base, left tip, right tip, grasp centre)")
            Tw = st.to_world(msg.header.frame_id, int(t), "keypoints")
            pts = np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses])
            kps.append(pts @ Tw[:3, :3].T + Tw[:3, 3])
        keypoints = np.stack(kps)
        if not st.m.gripper.topic:
            opening = np.linalg.norm(keypoints[:, 1] - keypoints[:, 2], axis=1)
        return keypoints, opening, None if ee_pose is None else ee_pose @ ee.gripper.T_pose_ee
    assert ee_pose is not None  # the mapping guarantees a pose source when there is no keypoints topic
    pairs = [ee.gripper.keypoints(ee_pose[k], float(opening[k])) for k in range(st.T)]
    return np.stack([p[0] for p in pairs]), opening, np.stack([p[1] for p in pairs])


def _closed(st: _Steps, opening: np.ndarray) -> np.ndarray:
    closed = opening < st.m.gripper.closed_below_m
    if st.m.gripper.closed_topic:
        for k, msg in enumerate(st.values(st.m.gripper.closed_topic, False)):
            if msg is not None:
                closed[k] = bool(msg.data)
    return closed


def _actions(st: _Steps, opening: np.ndarray, ee_pose: np.ndarray | None) -> list[np.ndarray | None]:
    """10-D action per step: derived from the next step's pose, or the bag's action topic."""
    m, T = st.m, st.T
    action: list[np.ndarray | None] = [None] * T
    if m.action.derive == "next_ee_pose":
        assert ee_pose is not None
        return [action_from_pose(ee_pose[min(k + 1, T - 1)], float(opening[min(k + 1, T - 1)])) for k in range(T)]
    if not m.action.topic:
        return action
    a_type = st.scan.streams[m.action.topic].msgtype
    for k, msg in enumerate(st.values(m.action.topic, False)):
        if msg is None:
            continue
        if a_type == T_POSE:
            Tw = st.to_world(msg.header.frame_id, int(st.times[k]), "action pose") @ pose_of(msg.pose)
            action[k] = action_from_pose(Tw @ m.end_effector.gripper.T_pose_ee, float(opening[k]))
        else:
            a = np.asarray(msg.data, dtype=np.float64)
            if a.shape != (10,):
                raise IngestError(f"bag {st.scan.bag}: {m.action.topic} carries {a.size} values; the platform's "
                                  "action is 10-D: position (3), 6D rotation (6), gripper opening (1)")
            action[k] = a
    return action


def _joints(st: _Steps) -> list[JointState | None]:
    m = st.m
    joints: list[JointState | None] = [None] * st.T
    if not m.joints.topic:
        return joints
    for k, msg in enumerate(st.values(m.joints.topic, False)):
        if msg is None:
            continue
        if m.joints.names:
            pos = _joint_positions(msg, list(m.joints.names), f"bag {st.scan.bag}: joints {m.joints.topic}")
            joints[k] = JointState(names=list(m.joints.names), position=pos)
        else:
            joints[k] = JointState(names=list(msg.name), position=np.asarray(msg.position, dtype=np.float64))
    return joints


def plan(scan: Scan, m: RosbagMapping, seg: Segment) -> Plan:
    """Everything the writer needs for one episode, computed (and checked) before it opens."""
    st = _Steps(scan, m, seg)
    image_topics = [c.color for c in m.cameras.values()] + [c.depth for c in m.cameras.values() if c.depth]
    image_sel = {t: st.select(t, True) for t in image_topics}
    keypoints, opening, ee_pose = _keypoints(st, _opening(st), _ee_poses(st))
    closed = _closed(st, opening)
    action = _actions(st, opening, ee_pose)
    joints = _joints(st)
    # Sub-goals follow what the operator commanded when the bag has it (the measured gap stalls at
    # the object's width on a grasp), else the measured opening.
    signal = opening
    if m.action.topic and all(a is not None for a in action):
        signal = np.array([a[9] for a in action])  # type: ignore[index]
    subgoals = gripper_subgoals(signal, keypoints, m.gripper.closed_below_m, m.gripper.open_above_m,
                                f"bag {scan.bag}: episode {seg.name}")
    mounted = [c.name for c in scan.cameras if not c.fixed]
    if mounted and ee_pose is None:
        raise IngestError(f"bag {scan.bag}: camera(s) {', '.join(mounted)} are mounted on the gripper "
                          "(parent_frame: ee), so every step needs the end-effector pose; map "
                          "end_effector.pose_topic, tf_frame or fk")
    return Plan(seg, st.times, image_sel, keypoints, opening, closed, ee_pose, action, joints, subgoals)
