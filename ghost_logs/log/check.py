"""``ghost logs check``: is a file a valid GHOST episode? Returns the list of problems found."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from ghost_logs.errors import LogFormatError
from ghost_logs.log import messages as m
from ghost_logs.log.decode import action_of
from ghost_logs.log.reader import EpisodeReader, decode_color, decode_depth, is_per_step

_EXPECTED_TYPES = {
    m.TOPIC_TF_STATIC: m.T_TF, m.TOPIC_TF: m.T_TF, m.TOPIC_JOINTS: m.T_JOINT_STATE, m.TOPIC_KEYPOINTS: m.T_KEYPOINTS,
    m.TOPIC_ACTION: m.T_ACTION, m.TOPIC_LANGUAGE: m.T_STRING, m.TOPIC_SUBGOALS: m.T_SUBGOAL, m.TOPIC_GOAL: m.T_GOAL,
    m.TOPIC_EVENTS: m.T_OUTCOME, m.TOPIC_ACTION_EXPERT: m.T_ACTION, m.TOPIC_INTERVENTION: m.T_BOOL,
    m.TOPIC_RECOVERY: m.T_STRING,
}


def _camera_of(topic: str) -> str | None:
    parts = topic.split("/")
    return parts[2] if len(parts) > 3 and parts[1] == "cameras" else None


def check_file(path: str | Path, *, deep: bool = False) -> list[str]:
    """Problems that make ``path`` an invalid episode; empty when valid.

    Every byte is CRC-checked (data section, summary, every chunk) and every message decoded;
    with ``deep`` every image too (otherwise the first of each stream). Counts come from the
    messages present, not from the summary's statistics (which must agree with them); every
    per-step topic has at most one message per step, at the step's log time, and
    ``/ee/keypoints`` exactly one.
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
        _check_header(reader, problems)
        present = _check_messages(reader, deep, problems)
        _check_counts(reader, present, problems)
    return problems


def _check_header(reader: EpisodeReader, problems: list[str]) -> None:
    rec, n = reader.record, reader.num_steps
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


def _check_messages(reader: EpisodeReader, deep: bool, problems: list[str]) -> Counter[str]:
    """Decode every message; per-step rules; the number of messages present per topic."""
    rec, n = reader.record, reader.num_steps
    present: Counter[str] = Counter()
    seen_first: set[str] = set()
    step_of = {int(t): k for k, t in enumerate(reader.step_times_ns)}
    on_step: dict[str, np.ndarray] = {}
    reported: set[tuple[str, str]] = set()  # (topic, rule): one problem per topic and rule

    def report(topic: str, rule: str, text: str) -> None:
        if (topic, rule) not in reported:
            reported.add((topic, rule))
            problems.append(text)

    try:
        for topic, t, msg in reader._messages():
            present[topic] += 1
            if t < rec.start_time_ns or (n and t > rec.end_time_ns):
                problems.append(f"{topic}: message at {t} ns lies outside the episode [{rec.start_time_ns}, {rec.end_time_ns}]")
                break
            if is_per_step(topic):
                k = step_of.get(t)
                if k is None:
                    report(topic, "clock", f"{topic}: a message at {t} ns is not on the step clock")
                else:
                    seen = on_step.setdefault(topic, np.zeros(n, dtype=bool))
                    if seen[k]:
                        report(topic, "twice", f"step {k} has two {topic} messages at {t} ns; the format allows "
                                               "one per step")
                    seen[k] = True
            if topic.endswith("/image"):
                cam = reader.cameras.get(_camera_of(topic) or "")
                if cam is not None and (deep or topic not in seen_first):
                    seen_first.add(topic)
                    img = decode_depth(msg) if "/depth/" in topic else decode_color(msg)
                    if img.shape[:2] != (cam.height, cam.width):
                        problems.append(f"{topic}: image is {img.shape[1]}x{img.shape[0]}, camera_info says {cam.width}x{cam.height}")
            elif topic == m.TOPIC_KEYPOINTS:
                if len(msg.points) != 4 or len(msg.confidence) != 4:
                    problems.append(f"{topic}: {len(msg.points)} keypoints at {t} ns, expected 4")
            elif topic in m.ACTION_TOPICS:
                try:
                    action_of(msg)
                except LogFormatError as exc:
                    problems.append(f"{topic} at {t} ns: {exc}")
            elif topic == m.TOPIC_SUBGOALS and not 0 <= msg.step < max(n, 1):
                problems.append(f"sub-goal {msg.index} refers to step {msg.step} of {n}")
    except LogFormatError as exc:
        problems.append(str(exc))
        return present
    kp = on_step.get(m.TOPIC_KEYPOINTS, np.zeros(n, dtype=bool))
    if n and not kp.all():
        missing = np.flatnonzero(~kp)
        problems.append(f"{m.TOPIC_KEYPOINTS}: {len(missing)} step(s) have no message (first: step {int(missing[0])}); "
                        "every step has exactly one")
    return present


def _check_counts(reader: EpisodeReader, present: Counter[str], problems: list[str]) -> None:
    n = reader.num_steps
    for topic, info in reader.topics.items():
        if info.count != present[topic]:
            problems.append(f"the summary's statistics count {info.count} messages on {topic}, but the file holds "
                            f"{present[topic]}")
    mounted = [c for c in reader.cameras.values() if not c.fixed]
    if mounted and present[m.TOPIC_TF] != n:
        problems.append(
            f"camera `{mounted[0].name}` is mounted on the gripper but /tf has {present[m.TOPIC_TF]} ee poses for {n} steps"
        )
    if present[m.TOPIC_KEYPOINTS] != n:
        problems.append(f"{m.TOPIC_KEYPOINTS} has {present[m.TOPIC_KEYPOINTS]} messages for {n} steps")
    for topic in reader.topics:
        if topic.endswith("/image") and present[topic] > n:
            problems.append(f"{topic} has {present[topic]} images for {n} steps")
