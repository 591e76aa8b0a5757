"""One episode file -> its catalog rows (Polars frames), or an ``invalid`` episodes row with the reason.

This is the only place the indexer reads an episode, and it reads only the summary, the
calibration and the small topics (never an image chunk): ``EpisodeReader`` opens the summary,
``trajectory()`` decodes ``/ee/keypoints``, ``/action``, ``/action/expert`` and ``/intervention``, then sub-goals, outcomes and goal
predictions are read from their own topics.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from ghost_logs import storage
from ghost_logs.catalog.annotations import read_annotations
from ghost_logs.catalog.derived_subgoals import trajectory_subgoal_rows, true_subgoal_rows
from ghost_logs.catalog.metadata import episode_overrides
from ghost_logs.errors import GhostError
from ghost_logs.log.records import EpisodeRecord

KP = pl.Array(pl.Float64, (4, 3))

# Polars schema of each table, in the DDL's column names (inserted BY NAME).
SCHEMAS: dict[str, dict[str, pl.DataType]] = {
    "episodes": {
        "path": pl.Utf8, "episode_id": pl.Utf8, "status": pl.Utf8, "reason": pl.Utf8, "size_bytes": pl.Int64,
        "mtime_ns": pl.Int64, "sha256": pl.Utf8, "annotations_path": pl.Utf8, "annotations_sha256": pl.Utf8,
        "duplicate_of": pl.Utf8, "indexed_at": pl.Datetime("us", "UTC"), "kind": pl.Utf8, "embodiment": pl.Utf8,
        "task": pl.Utf8, "instruction": pl.Utf8, "objects": pl.List(pl.Utf8), "variant": pl.Utf8, "source": pl.Utf8,
        "fps": pl.Float64, "seed": pl.Int64, "operator": pl.Utf8, "policy": pl.Utf8, "checkpoint": pl.Utf8,
        "extra_json": pl.Utf8, "success": pl.Boolean, "steps_completed": pl.Int32, "steps_total": pl.Int32,
        "score": pl.Float64, "failure_reason": pl.Utf8, "record_status": pl.Utf8, "num_steps": pl.Int32,
        "start_time_ns": pl.Int64, "end_time_ns": pl.Int64, "duration_s": pl.Float64, "cameras": pl.List(pl.Utf8),
        "num_subgoals": pl.Int32, "num_outcomes": pl.Int32, "num_goal_predictions": pl.Int32,
        "has_expert_action": pl.Boolean, "dart_noise_m": pl.Float64, "recovery": pl.Utf8, "miss_prob": pl.Float64,
        "relabelled_from": pl.Utf8, "has_intervention": pl.Boolean, "num_intervention_steps": pl.Int32,
        "recorded_at": pl.Utf8, "format_version": pl.Utf8, "software_version": pl.Utf8,
    },
    "cameras": {
        "episode_id": pl.Utf8, "camera": pl.Utf8, "width_px": pl.Int32, "height_px": pl.Int32,
        "K": pl.Array(pl.Float64, (3, 3)), "D": pl.List(pl.Float64), "parent_frame": pl.Utf8,
        "T_parent_optical": pl.Array(pl.Float64, (4, 4)), "T_world_optical": pl.Array(pl.Float64, (4, 4)),
        "has_depth": pl.Boolean,
    },
    "subgoals": {
        "episode_id": pl.Utf8, "source": pl.Utf8, "origin": pl.Utf8, "index": pl.Int32, "step": pl.Int32,
        "log_time_ns": pl.Int64, "time_s": pl.Float64, "label": pl.Utf8, "keypoints_m": KP,
    },
    "steps": {
        "episode_id": pl.Utf8, "step": pl.Int32, "log_time_ns": pl.Int64, "time_s": pl.Float64,
        "gripper_opening_m": pl.Float64, "gripper_closed": pl.Boolean, "keypoints_m": KP,
        "keypoint_confidence": pl.Array(pl.Float32, 4), "action": pl.Array(pl.Float64, 10),
    },
    "outcomes": {
        "episode_id": pl.Utf8, "subgoal_index": pl.Int32, "label": pl.Utf8, "step": pl.Int32,
        "log_time_ns": pl.Int64, "time_s": pl.Float64, "success": pl.Boolean, "failure_reason": pl.Utf8,
    },
    "goal_predictions": {
        "episode_id": pl.Utf8, "step": pl.Int32, "subgoal_index": pl.Int32, "policy": pl.Utf8,
        "log_time_ns": pl.Int64, "time_s": pl.Float64, "num_components": pl.Int32, "weights": pl.List(pl.Float64),
        "means_m": pl.List(KP), "sampled_m": KP, "target_m": KP, "target_source": pl.Utf8,
        "error_m": pl.Array(pl.Float64, 4), "mean_error_m": pl.Float64, "best_component_error_m": pl.Float64,
        "chosen_component_error_m": pl.Float64,
        "sigma_m": pl.Float64, "nll": pl.Float64,
    },
    "findings": {
        "episode_id": pl.Utf8, "rule": pl.Utf8, "severity": pl.Utf8, "first_step": pl.Int32, "last_step": pl.Int32,
        "value": pl.Float64, "expected": pl.Utf8, "message": pl.Utf8, "fix": pl.Utf8,
    },
    "episode_quality": {
        "episode_id": pl.Utf8, "quality_score": pl.Float64, "num_errors": pl.Int32, "num_warnings": pl.Int32,
        "num_info": pl.Int32,
    },
}

HASH_BLOCK = 1 << 20


def sha256_file(path: Path) -> str:
    """Streamed, so memory stays flat for multi-GB episodes (~700 MB/s here)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(HASH_BLOCK):
            h.update(block)
    return h.hexdigest()


def frame(table: str, rows: list[dict[str, Any]]) -> pl.DataFrame:
    return pl.DataFrame(rows, schema=SCHEMAS[table], orient="row") if rows else pl.DataFrame(schema=SCHEMAS[table])


@dataclass
class FileStat:
    key: str                # catalog path
    path: Path | str        # where it is now: a local path, or a URL (ghost_logs.storage)
    size_bytes: int
    mtime_ns: int
    sha256: str
    annotations_path: Path | str | None = None  # a URL beside a remote episode
    annotations_sha256: str | None = None


@dataclass
class EpisodeRows:
    """Everything one file contributes to the catalog."""

    episode: dict[str, Any]
    # Row dicts of the small tables: frames are built once per batch of files, not per file
    # (a Polars frame costs ~1 ms to build, whatever its size).
    rows: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    steps: pl.DataFrame | None = None   # built from numpy arrays, so a frame from the start

    @property
    def num_steps(self) -> int:
        return 0 if self.steps is None else self.steps.height

    @property
    def episode_id(self) -> str | None:
        return self.episode.get("episode_id")

    @property
    def status(self) -> str:
        return str(self.episode["status"])


def _base_row(st: FileStat, now: _dt.datetime) -> dict[str, Any]:
    return {
        "path": st.key, "size_bytes": st.size_bytes, "mtime_ns": st.mtime_ns, "sha256": st.sha256,
        "annotations_path": None if st.annotations_path is None else storage.name_of(st.annotations_path),
        "annotations_sha256": st.annotations_sha256, "indexed_at": now, "duplicate_of": None, "reason": "",
    }


def invalid_rows(st: FileStat, reason: str, now: _dt.datetime, *, episode_id: str | None = None,
                 duplicate_of: str | None = None) -> EpisodeRows:
    row = _base_row(st, now)
    row.update(status="invalid", reason=reason, episode_id=episode_id, duplicate_of=duplicate_of)
    return EpisodeRows(row)


def _record_fields(rec: EpisodeRecord) -> dict[str, Any]:
    """``episodes`` columns that come straight from the episode record."""
    info, out = rec.info, rec.outcome
    return dict(
        episode_id=rec.episode_id, kind=info.kind, embodiment=info.embodiment, task=info.task,
        instruction=info.instruction, objects=list(info.objects), variant=info.variant, source=info.source,
        fps=info.fps, seed=info.seed, operator=info.operator, policy=info.policy, checkpoint=info.checkpoint,
        extra_json=json.dumps(info.extra, sort_keys=True), success=out.success, steps_completed=out.steps_completed,
        steps_total=out.steps_total, score=out.score, failure_reason=out.failure_reason, record_status=rec.status,
        start_time_ns=rec.start_time_ns, end_time_ns=rec.end_time_ns, duration_s=rec.duration_s,
        recorded_at=rec.recorded_at, format_version=rec.format_version, software_version=rec.software_version,
        dart_noise_m=_extra_float(info.extra, "dart_noise_m"), miss_prob=_extra_float(info.extra, "miss_prob"),
        recovery=info.extra.get("recovery") or None, relabelled_from=info.extra.get("relabelled_from") or None,
    )


def _extra_float(extra: dict[str, str], key: str) -> float | None:
    """A numeric ``extra`` field as a number (NULL when absent or not a finite number)."""
    try:
        x = float(extra[key])
    except (KeyError, TypeError, ValueError):
        return None
    return x if np.isfinite(x) else None


def _recovery_columns(traj: dict[str, np.ndarray | None]) -> dict[str, Any]:
    """The columns a split selects recovery data by that come from the episode's topics."""
    expert, iv = traj.get("expert_action"), traj.get("intervention")
    return {"has_expert_action": expert is not None and bool(np.isfinite(expert).all(axis=1).any()),
            "has_intervention": iv is not None and bool(iv.any()),
            "num_intervention_steps": 0 if iv is None else int(iv.sum())}


def _kp_or_none(a: np.ndarray) -> list[list[float]] | None:
    return None if not np.all(np.isfinite(a)) else a.tolist()


def read_episode_rows(st: FileStat, now: _dt.datetime | None = None) -> EpisodeRows:
    """Read one file. Never raises for a bad file: it becomes an ``invalid`` row with the reason."""
    from ghost_logs.log.reader import UnclosedEpisodeError

    now = now or _dt.datetime.now(_dt.UTC)
    try:
        return _read(st, now)
    except UnclosedEpisodeError as exc:  # killed or still recording: listed with what it is, no steps
        row = _base_row(st, now)
        row.update(_record_fields(exc.record), status="incomplete", reason=str(exc), num_steps=0, cameras=exc.record.cameras,
                   num_subgoals=0, num_outcomes=0, num_goal_predictions=0)
        return EpisodeRows(row)
    except GhostError as exc:
        return invalid_rows(st, str(exc), now)
    except Exception as exc:  # a reader bug on a strange file must still leave a row, not a crash
        return invalid_rows(st, f"{st.path}: unexpected {type(exc).__name__} while reading: {exc}", now)


def _read(st: FileStat, now: _dt.datetime) -> EpisodeRows:
    from ghost_logs.log.reader import EpisodeReader  # heavy import (cv2); only the indexer needs it

    with EpisodeReader(st.path) as r:
        rec = r.record
        cams = r.cameras
        traj = r.trajectory()
        file_subgoals = r.subgoals()
        outcomes = r.outcomes()
        goals = r.goal_predictions()
        uncalibrated = r.uncalibrated_cameras()
        doctor_rows = _doctor_rows(rec.episode_id, r) if not uncalibrated else {}
    eid = rec.episode_id
    t = traj["log_time_ns"]
    t0 = int(t[0]) if len(t) else rec.start_time_ns
    if uncalibrated:
        return invalid_rows(
            st, f"{st.path}: images from camera(s) {', '.join(uncalibrated)} but no calibration (camera_info and "
            "/tf_static world->optical); re-record or re-import with calibration", now, episode_id=eid)
    try:
        subgoal_rows = _subgoal_rows(st, eid, file_subgoals, traj, t0)
    except GhostError as exc:
        return invalid_rows(st, str(exc), now, episode_id=eid)
    if rec.info.kind == "rollout" and not any(r["source"] == "gripper" for r in subgoal_rows):
        subgoal_rows = trajectory_subgoal_rows(eid, traj, t0) + subgoal_rows  # the runner records none
    outcome_rows = _outcome_rows(eid, outcomes, t0)
    goal_rows = _goal_rows(eid, goals, subgoal_rows, t0)
    if rec.info.kind == "rollout":  # after _goal_rows: a prediction is never scored against its own target
        subgoal_rows += true_subgoal_rows(eid, goals, traj, t0)
    status, reason = ("ok", "") if rec.status == "complete" else (
        "incomplete", f"{st.path}: the record says '{rec.status}' (recovered from an unclosed recording)")
    row = _base_row(st, now)
    row.update(
        _record_fields(rec), status=status, reason=reason, num_steps=len(t), cameras=sorted(cams),
        num_subgoals=len(subgoal_rows), num_outcomes=len(outcome_rows), num_goal_predictions=len(goal_rows),
        **_recovery_columns(traj),
    )
    try:  # outcome and metadata corrections from the episode's `.meta.json` sidecar
        if not (isinstance(st.path, str) and st.annotations_sha256 is None):  # the listing showed none remotely
            row.update(episode_overrides(st.path, eid))
    except GhostError as exc:
        return invalid_rows(st, str(exc), now, episode_id=eid)
    return EpisodeRows(row, {"cameras": _camera_rows(eid, cams), "subgoals": subgoal_rows, "outcomes": outcome_rows,
                             "goal_predictions": goal_rows, **doctor_rows}, _steps_frame(eid, traj, t0))


def _doctor_rows(eid: str, reader: Any) -> dict[str, list[dict[str, Any]]]:
    """``findings`` and ``episode_quality`` rows: `ghost doctor` without its image checks."""
    from ghost_logs.doctor.findings import Finding
    from ghost_logs.doctor.run import check_reader
    from ghost_logs.doctor.score import quality_score

    try:
        findings, _ = check_reader(reader)
    except GhostError:
        raise  # the file itself is bad: the episode's invalid row says why
    except Exception as exc:  # a bug in a check must not drop a readable episode from the catalog
        findings = [Finding(rule="DOC001", severity="warn", episode_id=eid, path=str(reader.path),
                            message=f"the doctor's checks failed on this episode ({type(exc).__name__}: {exc})",
                            fix="report it with the episode attached; run `ghost doctor` on it for details")]
    rows = [{"episode_id": eid, "rule": f.rule, "severity": f.severity, "first_step": f.first_step,
             "last_step": f.last_step, "value": f.value, "expected": f.expected, "message": f.message, "fix": f.fix}
            for f in findings]
    quality = {"episode_id": eid, "quality_score": quality_score(findings),
               **{f"num_{name}": sum(f.severity == sev for f in findings)
                  for name, sev in (("errors", "error"), ("warnings", "warn"), ("info", "info"))}}
    return {"findings": rows, "episode_quality": [quality]}


def _steps_frame(eid: str, traj: dict[str, np.ndarray | None], t0: int) -> pl.DataFrame:
    """One row per step; a step whose keypoints (or action) message is missing stores NULL, not NaN."""
    t = traj["log_time_ns"]
    n = len(t)
    kp, action = traj["keypoints"], traj["action"]
    steps = pl.DataFrame(
        {
            "episode_id": [eid] * n, "step": np.arange(n, dtype=np.int32), "log_time_ns": t.astype(np.int64),
            "time_s": (t - t0) / 1e9,
            "gripper_opening_m": traj["gripper_opening_m"],
            "gripper_closed": traj["gripper_closed"],
            "keypoints_m": pl.Series(kp, dtype=KP),
            "keypoint_confidence": pl.Series(traj["keypoint_confidence"].astype(np.float32),
                                             dtype=pl.Array(pl.Float32, 4)),
            "action": pl.Series(action if action is not None else np.full((n, 10), np.nan),
                                dtype=pl.Array(pl.Float64, 10)),
        },
        schema=SCHEMAS["steps"],
    )
    kp_missing = ~np.all(np.isfinite(kp.reshape(n, -1)), axis=1) if n else np.zeros(0, bool)
    act_missing = np.ones(n, bool) if action is None else ~np.all(np.isfinite(action), axis=1)
    return steps.with_columns(
        pl.when(pl.Series(kp_missing)).then(None).otherwise(pl.col(c)).alias(c)
        for c in ("keypoints_m", "keypoint_confidence", "gripper_opening_m", "gripper_closed")
    ).with_columns(pl.when(pl.Series(act_missing)).then(None).otherwise(pl.col("action")).alias("action"))


def _subgoal_rows(st: FileStat, eid: str, file_subgoals: list[Any], traj: dict[str, np.ndarray | None],
                  t0: int) -> list[dict[str, Any]]:
    """The file's gripper sub-goals always; annotations from the sidecar when there is one (else
    the file's). Raises :class:`GhostError` for a sidecar that does not fit the episode."""
    t, kp = traj["log_time_ns"], traj["keypoints"]
    n = len(t)
    sidecar = None
    if st.annotations_path is not None:
        sidecar = read_annotations(st.annotations_path)
        if sidecar.episode_id and sidecar.episode_id != eid:
            raise GhostError(f"{st.annotations_path}: annotations are for episode {sidecar.episode_id}, "
                             f"not {eid}; move or delete the sidecar")
    rows = [{"episode_id": eid, "source": sg.source, "origin": "file", "index": sg.index, "step": sg.step,
             "log_time_ns": sg.log_time_ns, "time_s": _rel_s(sg.log_time_ns, t0), "label": sg.label,
             "keypoints_m": sg.keypoints.tolist()}
            for sg in file_subgoals if sidecar is None or sg.source != "annotation"]
    for i, a in enumerate(sidecar.annotations if sidecar is not None else []):
        if a.step >= n or not np.all(np.isfinite(kp[a.step])):
            raise GhostError(
                f"{st.annotations_path}: annotation {a.label!r} at step {a.step} has no keypoints in the "
                f"episode ({n} steps); fix it with `ghost annotate {st.path} --step {a.step} --remove`")
        rows.append({"episode_id": eid, "source": "annotation", "origin": "sidecar", "index": i, "step": a.step,
                     "log_time_ns": int(t[a.step]), "time_s": _rel_s(int(t[a.step]), t0), "label": a.label,
                     "keypoints_m": kp[a.step].tolist()})
    return rows


def _rel_s(t_ns: int | None, t0: int) -> float | None:
    return None if t_ns is None else (int(t_ns) - t0) / 1e9


def _outcome_rows(eid: str, outcomes: list[Any], t0: int) -> list[dict[str, Any]]:
    return [
        {"episode_id": eid, "subgoal_index": o.subgoal_index, "label": o.label, "step": o.step,
         "log_time_ns": o.log_time_ns, "time_s": _rel_s(o.log_time_ns, t0), "success": bool(o.success),
         "failure_reason": o.failure_reason}
        for o in outcomes
    ]


def _goal_rows(eid: str, goals: list[Any], subgoal_rows: list[dict[str, Any]], t0: int) -> list[dict[str, Any]]:
    """Each prediction scored against its true sub-goal: the message's target, else the episode's
    sub-goal of that index (a gripper one before an annotation)."""
    truth = {}
    for row in subgoal_rows:
        if row["source"] == "gripper" or row["index"] not in truth:
            truth[row["index"]] = np.asarray(row["keypoints_m"])
    out = []
    for g in goals:
        target, target_source = (g.target, "message") if g.target is not None else (
            (truth[g.subgoal_index], "subgoal") if g.subgoal_index in truth else (None, None))
        err = best = mean = chosen = None
        if target is not None:
            e = np.linalg.norm(g.sampled - target, axis=1)
            err, mean = e.tolist(), float(e.mean())
            if len(g.weights):  # per component: mean keypoint error to the truth; chosen = nearest the sample
                comp = np.linalg.norm(g.means - target[None], axis=2).mean(axis=1)
                best = float(comp.min())
                chosen = float(comp[np.argmin(np.linalg.norm(g.means - g.sampled[None], axis=2).mean(axis=1))])
        out.append({
            "episode_id": eid, "step": g.step, "subgoal_index": g.subgoal_index, "policy": g.policy,
            "log_time_ns": g.log_time_ns, "time_s": _rel_s(g.log_time_ns, t0), "num_components": len(g.weights),
            "weights": g.weights.tolist(), "means_m": g.means.tolist(), "sampled_m": g.sampled.tolist(),
            "target_m": None if target is None else np.asarray(target).tolist(), "target_source": target_source,
            "error_m": err, "mean_error_m": mean, "best_component_error_m": best,
            "chosen_component_error_m": chosen, "sigma_m": g.sigma_m, "nll": g.nll,
        })
    return out


def _camera_rows(eid: str, cams: dict[str, Any]) -> list[dict[str, Any]]:
    return [
        {"episode_id": eid, "camera": c.name, "width_px": c.width, "height_px": c.height, "K": c.K.tolist(),
         "D": c.D.tolist(), "parent_frame": c.parent_frame, "T_parent_optical": c.T_parent_optical.tolist(),
         "T_world_optical": None if c.T_world_optical is None else c.T_world_optical.tolist(),
         "has_depth": c.has_depth}
        for c in cams.values()
    ]
