"""``ghost logs check``: is a file a valid GHOST episode? Returns the list of problems found."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ghost_logs.errors import LogFormatError
from ghost_logs.log import messages as m
from ghost_logs.log.reader import EpisodeReader, decode_color, decode_depth

_EXPECTED_TYPES = {
    m.TOPIC_TF_STATIC: m.T_TF, m.TOPIC_TF: m.T_TF, m.TOPIC_JOINTS: m.T_JOINT_STATE, m.TOPIC_KEYPOINTS: m.T_KEYPOINTS,
    m.TOPIC_ACTION: m.T_ACTION, m.TOPIC_LANGUAGE: m.T_STRING, m.TOPIC_SUBGOALS: m.T_SUBGOAL, m.TOPIC_GOAL: m.T_GOAL,
    m.TOPIC_EVENTS: m.T_OUTCOME,
}


def _camera_of(topic: str) -> str | None:
    parts = topic.split("/")
    return parts[2] if len(parts) > 3 and parts[1] == "cameras" else None


def check_file(path: str | Path, *, deep: bool = False) -> list[str]:
    """Problems that make ``path`` an invalid episode; empty when valid.

    Every byte is CRC-checked (data section, summary, every chunk) and every message decoded;
    with ``deep`` every image too (otherwise the first of each stream).
    """
    try:
        reader = EpisodeReader(path)
    except LogFormatError as exc:
        return [str(exc)]
    problems: list[str] = []
    with reader:
        try:
            reader.verify(chunks=False)  # the chunks are CRC-checked as the messages below are read
        except LogFormatError as exc:
            problems.append(str(exc))
        rec = reader.record
        n = reader.num_steps
        if rec.num_steps != n:
            problems.append(f"the record says {rec.num_steps} steps but the step clock has {n}")
        if n and np.any(np.diff(reader.step_times_ns) <= 0):
            problems.append("step times do not increase")
        for topic, info in reader.topics.items():
            want = _EXPECTED_TYPES.get(topic)
            if want and info.type != want:
                problems.append(f"topic {topic} has type {info.type}, expected {want}")
        # calibration: every camera that carries images must have camera_info and extrinsics
        info_cams = {_camera_of(t) for t in reader.topics if t.endswith("/camera_info")}
        for cam in reader.uncalibrated_cameras():
            if cam not in info_cams:
                problems.append(f"camera `{cam}` has images but no camera_info")
            else:
                problems.append(
                    f"camera `{cam}` has no extrinsics on /tf_static (world -> {m.optical_frame(cam)}, "
                    f"or ee -> {m.optical_frame(cam)} for a wrist camera)"
                )
        mounted = [c for c in reader.cameras.values() if not c.fixed]
        ee_count = reader.topics[m.TOPIC_TF].count if m.TOPIC_TF in reader.topics else 0
        if mounted and ee_count != n:
            problems.append(
                f"camera `{mounted[0].name}` is mounted on the gripper but /tf has {ee_count} ee poses for {n} steps"
            )
        kp = reader.topics.get(m.TOPIC_KEYPOINTS)
        if (0 if kp is None else kp.count) != n:
            problems.append(f"{m.TOPIC_KEYPOINTS} has {0 if kp is None else kp.count} messages for {n} steps")
        for topic, info in reader.topics.items():
            if topic.endswith("/image") and info.count > n:
                problems.append(f"{topic} has {info.count} images for {n} steps")
        seen_first: set[str] = set()
        step_set = set(int(t) for t in reader.step_times_ns)
        try:
            for topic, t, msg in reader._messages():
                if t < rec.start_time_ns or (n and t > rec.end_time_ns):
                    problems.append(f"{topic}: message at {t} ns lies outside the episode [{rec.start_time_ns}, {rec.end_time_ns}]")
                    break
                if topic.endswith("/image"):
                    if t not in step_set:
                        problems.append(f"{topic}: image at {t} ns is not on the step clock")
                    cam = reader.cameras.get(_camera_of(topic) or "")
                    if cam is not None and (deep or topic not in seen_first):
                        seen_first.add(topic)
                        img = decode_depth(msg) if "/depth/" in topic else decode_color(msg)
                        if img.shape[:2] != (cam.height, cam.width):
                            problems.append(f"{topic}: image is {img.shape[1]}x{img.shape[0]}, camera_info says {cam.width}x{cam.height}")
                elif topic == m.TOPIC_KEYPOINTS:
                    if len(msg.points) != 4 or len(msg.confidence) != 4:
                        problems.append(f"{topic}: {len(msg.points)} keypoints at {t} ns, expected 4")
                elif topic == m.TOPIC_SUBGOALS and not 0 <= msg.step < max(n, 1):
                    problems.append(f"sub-goal {msg.index} refers to step {msg.step} of {n}")
        except LogFormatError as exc:
            problems.append(str(exc))
    return problems
