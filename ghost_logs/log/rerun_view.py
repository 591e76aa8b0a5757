"""Episodes in Rerun: cameras in 3D at their logged calibration, images, depth, keypoints, sub-goals,
and for rollouts the policy's goal predictions over time (GMM components sized by weight, the
sampled goal, the true goal, the goal error).

``ghost logs view FILE --rrd OUT.rrd`` writes a recording that ``rerun OUT.rrd`` opens; the
entity tree mirrors the log's frames (``world/cameras/<cam>`` is ``<cam>_optical``), so a
calibration error shows as keypoints that miss the gripper in the image views.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
from tqdm import tqdm

from ghost_logs import storage
from ghost_logs.log.reader import EpisodeReader

KEYPOINT_COLORS = np.array([[230, 60, 60], [60, 200, 60], [60, 120, 230], [240, 200, 40]], dtype=np.uint8)


GOAL_COLORS = {"sampled": [255, 140, 0], "target": [0, 220, 220], "component": [235, 235, 235]}


def export_rrd(episode: str | Path, rrd: str | Path, *, images: bool = True, every: int = 1,
               annotations: list[tuple[int, str]] | None = None) -> Path:
    """Write ``episode`` as a Rerun recording ``rrd``; timelines ``step`` and ``log_time``.

    ``annotations``: the (step, label) list of the episode's annotation sidecar, when it has one;
    it replaces the annotation sub-goals recorded in the file (the catalog's rule), each logged at
    the keypoints of its step under ``world/annotations``.
    """
    rrd = Path(rrd)
    with EpisodeReader(episode) as r:
        rec = rr.RecordingStream("ghost", recording_id=r.record.episode_id)
        # the SDK would stamp every row's `log_time` with the export's wall clock, over the episode's own
        rec.set_log_time_enabled(False)
        rec.save(str(rrd))
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("instruction", rr.TextDocument(r.instruction or "(none)"), static=True)
        for name, cam in r.cameras.items():
            if cam.fixed:  # a wrist camera's pose is logged per step below
                T = cam.T_world_optical
                rec.log(f"world/cameras/{name}", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True)
            rec.log(f"world/cameras/{name}", rr.Pinhole(image_from_camera=cam.K, width=cam.width, height=cam.height,
                                                        camera_xyz=rr.ViewCoordinates.RDF), static=True)
        for sg in r.subgoals():
            if annotations is not None and sg.source == "annotation":
                continue  # the sidecar's list wins
            rec.log(f"world/subgoals/{sg.index}_{sg.label}",
                    rr.Points3D(sg.keypoints, colors=KEYPOINT_COLORS, radii=0.008, labels=[sg.label] * 4), static=True)
        _log_annotations(rec, r, annotations or [])
        _log_goals(rec, r)
        steps = r.iter_steps(images=images)
        for step in tqdm(steps, total=r.num_steps, desc=f"rerun {storage.name_of(r.path)}", unit="step", leave=False):
            if step.index % every:
                continue
            rec.set_time("step", sequence=step.index)
            rec.set_time("log_time", timestamp=np.datetime64(step.log_time_ns, "ns"))
            for name, T in step.camera_poses.items():
                if not r.cameras[name].fixed:
                    rec.log(f"world/cameras/{name}", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            for name, rgb in step.color.items():
                rec.log(f"world/cameras/{name}/color", rr.Image(rgb))
            for name, depth in step.depth_mm.items():
                rec.log(f"world/cameras/{name}/depth", rr.DepthImage(depth, meter=1000.0))
            if step.keypoints is not None:
                rec.log("world/ee/keypoints", rr.Points3D(step.keypoints, colors=KEYPOINT_COLORS, radii=0.005))
                rec.log("gripper/opening_m", rr.Scalars(step.gripper_opening_m))
            if step.action is not None:
                rec.log("world/ee/action", rr.Points3D(step.action[None, :3], radii=0.004, colors=[[255, 255, 255]]))
        for o in r.outcomes():
            rec.set_time("step", sequence=o.step)
            rec.log("events", rr.TextLog(f"{o.label}: {'success' if o.success else 'FAILED ' + o.failure_reason}",
                                         level="INFO" if o.success else "WARN"))
        rec.flush()
    return rrd


def _log_annotations(rec: rr.RecordingStream, r: EpisodeReader, annotations: list[tuple[int, str]]) -> None:
    kp = r.trajectory()["keypoints"]
    for i, (step, label) in enumerate(sorted(annotations)):
        if 0 <= step < len(kp) and np.all(np.isfinite(kp[step])):
            rec.log(f"world/annotations/{i}_{label}",
                    rr.Points3D(kp[step], colors=KEYPOINT_COLORS, radii=0.008, labels=[label] * 4), static=True)


def _log_goals(rec: rr.RecordingStream, r: EpisodeReader) -> None:
    """Rollouts: each goal prediction at its step; components sized by weight (largest 1.5 cm)."""
    for g in r.goal_predictions():
        rec.set_time("step", sequence=g.step)
        if g.log_time_ns is not None:
            rec.set_time("log_time", timestamp=np.datetime64(g.log_time_ns, "ns"))
        radii = np.repeat(0.015 * g.weights / max(float(g.weights.max()), 1e-9), 4)
        rec.log("world/policy/goal/components", rr.Points3D(g.means.reshape(-1, 3), radii=radii,
                                                            colors=GOAL_COLORS["component"],
                                                            class_ids=np.repeat(np.arange(len(g.weights)), 4)))
        rec.log("world/policy/goal/sampled", rr.Points3D(g.sampled, radii=0.006, colors=GOAL_COLORS["sampled"]))
        rec.log("policy/goal/subgoal_index", rr.Scalars(float(g.subgoal_index)))
        if g.target is not None:
            rec.log("world/policy/goal/target", rr.Points3D(g.target, radii=0.006, colors=GOAL_COLORS["target"]))
            rec.log("policy/goal/error_m", rr.Scalars(float(np.linalg.norm(g.sampled - g.target, axis=1).mean())))
