"""One episode opened for viewing: its catalog rows, and any step's images with calibrated overlays.

Per-episode tables (sub-goals with annotations, outcomes, goal predictions, the step timeline)
come from the catalog; images come from the ``.mcap`` one step at a time
(:meth:`EpisodeReader.step` reads only the chunks around it). Overlays are projected with the
logged calibration through :mod:`ghost_logs.geometry` — fixed cameras with their extrinsics,
wrist cameras through the step's ee pose — and the goal heatmaps are the training ones
(:func:`ghost_logs.geometry.goal_heatmaps`).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import polars as pl

from ghost_logs import storage
from ghost_logs.analysis.findings import episode_findings
from ghost_logs.catalog.annotations import read_annotations, sidecar_exists
from ghost_logs.catalog.catalog import Catalog
from ghost_logs.errors import CatalogError, GhostError
from ghost_logs.geometry import goal_heatmaps, project_points, roll_pitch_yaw_from_matrix, scale_intrinsics
from ghost_logs.workspace import annotations_path

# RGB colours of the 4 keypoints (base, left tip, right tip, grasp centre), sub-goals, GMM.
KEYPOINT_RGB = ((230, 60, 60), (60, 200, 60), (60, 120, 230), (240, 200, 40))
SUBGOAL_RGB = (255, 0, 255)
SAMPLED_RGB = (255, 140, 0)
TRUE_RGB = (0, 255, 255)
COMPONENT_RGB = (255, 255, 255)
HEATMAP_WIDTH_PX = 128
MAX_PIXEL = 1e5  # a projected point farther off the image than this is not drawn (lines to it neither)
SOURCE_ORDER = {"gripper": 0, "annotation": 1, "true": 2}  # which sub-goal is "next" when two share a step


@dataclass
class Overlays:
    """What to draw on the images."""

    keypoints: bool = True
    subgoal: bool = True
    heatmap: bool = False
    gmm: bool = True
    display_width_px: int = 320


@dataclass
class CameraFrame:
    """One camera at one step, composed for display: ``rgb`` (H, W, 3) uint8, ``depth_rgb`` colour map or None."""

    camera: str
    rgb: np.ndarray
    depth_rgb: np.ndarray | None
    depth_range_mm: tuple[int, int] | None = None
    notes: list[str] = field(default_factory=list)


class EpisodeView:
    """An episode of ``catalog`` by id. Raises :class:`CatalogError` naming what is missing
    (unknown id, invalid episode, file deleted after indexing)."""

    def __init__(self, catalog: Catalog, episode_id: str) -> None:
        rows = catalog.episodes("episode_id = $id", {"id": episode_id})
        if rows.height == 0:
            raise CatalogError(f"episode {episode_id} is not in the catalog {catalog.path}; re-run `ghost index`")
        self.row = rows.row(0, named=True)
        self.episode_id = episode_id
        self.path: Path | str = catalog.episode_path(self.row["path"])  # a URL in a remote workspace
        if self.row["status"] == "invalid":
            raise CatalogError(f"{self.row['path']}: invalid episode ({self.row['reason']})")
        if storage.stat(self.path) is None:
            raise CatalogError(f"{self.row['path']}: the file was indexed but is gone; restore it or re-run "
                               f"`ghost index --workspace {catalog.workspace.name}` to drop it")
        params = {"id": episode_id}
        self.cameras = catalog.cameras("episode_id = $id", params)
        self.subgoals = catalog.subgoals("episode_id = $id", params)
        self.outcomes = catalog.outcomes("episode_id = $id", params)
        self.goals = catalog.goal_predictions("episode_id = $id", params)
        self.steps = catalog.steps("episode_id = $id", params, columns=[
            "step", "time_s", "gripper_opening_m", "gripper_closed", "keypoint_confidence", "keypoints_m", "action"])
        self.num_steps = int(self.row["num_steps"] or 0)
        self.findings = episode_findings(catalog, episode_id)  # `ghost doctor`'s, worst first
        self._memo: dict[tuple, dict | None] = {}  # per-step lookups of the catalog tables above
        self._reader = None
        self._lock = threading.Lock()  # one reader, shared by the reruns of a dashboard session

    # ------------------------------------------------------------------ catalog side
    @property
    def is_rollout(self) -> bool:
        return self.row["kind"] == "rollout"

    def missing(self) -> list[str]:
        """What this episode lacks that the view would show (for a one-line notice each)."""
        out = []
        if self.num_steps == 0:
            out.append("no steps (an incomplete recording); recover it with `ghost logs recover`")
        if self.cameras.height == 0:
            out.append("no calibrated camera: no images")
        elif not self.cameras["has_depth"].any():
            out.append("no depth stream on any camera")
        if self.subgoals.height == 0:
            out.append("no sub-goals (neither from the gripper nor annotated)")
        if self.is_rollout and self.goals.height == 0:
            out.append("no goal predictions logged")
        return out

    def next_subgoal(self, step: int, source: str | None = None) -> dict | None:
        """The first sub-goal at or after ``step`` of ``source``; by default a gripper or annotated one
        (gripper first at a shared step), a rollout's true sub-goal only where neither is ahead.
        Remembered per (step, source): every composed step asks (playback: 15 times a second)."""
        key = ("next_subgoal", step, source)
        if key not in self._memo:
            self._memo[key] = self._next_subgoal(step, source)
        return self._memo[key]

    def _next_subgoal(self, step: int, source: str | None) -> dict | None:
        sg = self.subgoals if source is None else self.subgoals.filter(pl.col("source") == source)
        rank = pl.col("source").replace_strict(SOURCE_ORDER, default=len(SOURCE_ORDER), return_dtype=pl.Int32)
        ahead = sg.filter(pl.col("step") >= step).with_columns(rank.alias("_rank"))
        if source is None and (ahead["_rank"] < SOURCE_ORDER["true"]).any():
            ahead = ahead.filter(pl.col("_rank") < SOURCE_ORDER["true"])
        ahead = ahead.sort("step", "_rank").drop("_rank")
        return ahead.row(0, named=True) if ahead.height else None

    def same_subgoal_step(self, other: EpisodeView, step: int) -> int:
        """The step of this episode that matches ``other``'s ``step`` by sub-goal: as many steps before
        this episode's sub-goal of the same source and index as ``step`` is before ``other``'s next
        one (clipped to the episode); ``step`` itself when either has no such sub-goal."""
        nxt = other.next_subgoal(step)
        if nxt is None:
            return min(step, max(self.num_steps - 1, 0))
        mine = self.subgoals.filter((pl.col("source") == nxt["source"]) & (pl.col("index") == nxt["index"]))
        if mine.height == 0:
            return min(step, max(self.num_steps - 1, 0))
        return int(min(max(int(mine["step"][0]) - (int(nxt["step"]) - step), 0), max(self.num_steps - 1, 0)))

    def signals(self) -> pl.DataFrame:
        """Per-step signals in long form (``group`` with its unit, ``signal``, ``step``, ``value``): the
        commanded action (position, 6D rotation, gripper) and the grasp-centre keypoint (world) from
        the catalog; the joint positions and the end effector's pose (``/tf``: position, roll / pitch /
        yaw) from the file's small topics (read once per view; no image is read)."""
        s = self.steps.select("step", "keypoints_m", "action")
        parts = []
        names = [("action: position (m)", ("x", "y", "z"), 0), ("action: rotation (6D, unitless)",
                 tuple(f"r{i}" for i in range(6)), 3), ("action: gripper (m)", ("opening",), 9)]
        for group, sigs, first in names:
            for i, name in enumerate(sigs):
                parts.append(s.select("step", pl.col("action").arr.get(first + i, null_on_oob=True).alias("value"))
                             .with_columns(pl.lit(group).alias("group"), pl.lit(name).alias("signal")))
        for i, name in enumerate(("x", "y", "z")):
            parts.append(s.select("step", pl.col("keypoints_m").arr.get(3, null_on_oob=True).arr.get(i, null_on_oob=True)
                                  .alias("value")).with_columns(pl.lit("grasp centre, world (m)").alias("group"),
                                                                pl.lit(name).alias("signal")))
        out = pl.concat(parts).select("group", "signal", "step", "value").drop_nulls("value")
        return pl.concat([out, self.robot_signals()], how="vertical_relaxed")

    def robot_signals(self) -> pl.DataFrame:
        """Joint positions (``/joint_states``: rad for hinges, m for the fingers' slides) and the end
        effector's world pose per step, long form as :meth:`signals`; remembered per view."""
        key = ("robot_signals",)
        if key not in self._memo:
            self._memo[key] = self._robot_signals()
        return self._memo[key]

    def _robot_signals(self) -> pl.DataFrame:
        rows: dict[str, list] = {"group": [], "signal": [], "step": [], "value": []}

        def add(group: str, signal: str, step: int, value: float) -> None:
            if np.isfinite(value):
                rows["group"].append(group)
                rows["signal"].append(signal)
                rows["step"].append(step)
                rows["value"].append(float(value))

        with self._lock:
            try:
                for st in self._open().iter_steps(images=False):
                    if st.joints is not None:
                        for name, q in zip(st.joints.names, st.joints.position, strict=False):
                            add("joints: position (rad; fingers m)", name.rsplit("/", 1)[-1], st.index, q)
                    if st.ee_pose is not None:
                        for name, v in zip("xyz", st.ee_pose[:3, 3], strict=True):
                            add("end effector, world: position (m)", name, st.index, v)
                        for name, v in zip(("roll", "pitch", "yaw"),
                                           np.degrees(roll_pitch_yaw_from_matrix(st.ee_pose[:3, :3])), strict=True):
                            add("end effector, world: rotation (deg)", name, st.index, v)
            except GhostError as exc:
                raise CatalogError(f"{self.row['path']}: its joints and poses could not be read ({exc})") from None
        return pl.DataFrame(rows, schema={"group": pl.Utf8, "signal": pl.Utf8, "step": pl.Int32, "value": pl.Float64})

    def goal_at(self, step: int) -> dict | None:
        """The latest goal prediction made at or before ``step`` (remembered per step)."""
        key = ("goal_at", step)
        if key not in self._memo:
            self._memo[key] = self._goal_at(step)
        return self._memo[key]

    def _goal_at(self, step: int) -> dict | None:
        before = self.goals.filter(pl.col("step") <= step).sort("step")
        return before.row(-1, named=True) if before.height else None

    def timeline(self) -> pl.DataFrame:
        """Per step: time_s, gripper_opening_mm, gripper_closed, min_keypoint_confidence."""
        s = self.steps
        if s.height == 0:
            return pl.DataFrame(schema={"step": pl.Int32, "time_s": pl.Float64, "gripper_opening_mm": pl.Float64,
                                        "gripper_closed": pl.Boolean, "min_keypoint_confidence": pl.Float32})
        return s.select("step", "time_s", (pl.col("gripper_opening_m") * 1000).alias("gripper_opening_mm"),
                        "gripper_closed",
                        pl.col("keypoint_confidence").arr.min().alias("min_keypoint_confidence"))

    def goal_error_timeline(self) -> pl.DataFrame:
        """Per goal prediction: step, subgoal_index, mean_error_m, best_component_error_m."""
        return self.goals.select("step", "time_s", "subgoal_index", "mean_error_m", "best_component_error_m")

    def failing_step(self) -> int | None:
        failed = self.outcomes.filter(~pl.col("success")).sort("step")
        return int(failed["step"][0]) if failed.height else None

    # ------------------------------------------------------------------ images
    def _open(self):  # noqa: ANN202 - EpisodeReader, imported lazily (cv2)
        from ghost_logs.log.reader import EpisodeReader

        if self._reader is None:
            try:
                self._reader = EpisodeReader(self.path)
            except FileNotFoundError:
                raise CatalogError(f"{self.row['path']}: the file was indexed but is gone") from None
        return self._reader

    def frames(self, step: int, overlays: Overlays | None = None) -> list[CameraFrame]:
        """Every camera at ``step``, decoded (this step only) and composed with ``overlays``."""
        return self._frames(step, overlays or Overlays())

    def _frames(self, step: int, ov: Overlays) -> list[CameraFrame]:
        if not 0 <= step < max(self.num_steps, 1) or self.num_steps == 0:
            raise CatalogError(f"{self.row['path']}: step {step} is out of range (0..{self.num_steps - 1})")
        with self._lock:
            try:
                st = self._open().step(step)
            except GhostError as exc:
                raise CatalogError(f"{self.row['path']}: step {step} could not be read ({exc})") from None
        sub = self.next_subgoal(step) if ov.subgoal or ov.heatmap else None
        goal = self.goal_at(step) if ov.gmm else None
        out = []
        for cam in self.cameras.iter_rows(named=True):
            name = cam["camera"]
            rgb = st.color.get(name)
            if rgb is None:
                continue
            out.append(self._compose(cam, rgb, st.depth_mm.get(name), st.camera_poses.get(name), st.keypoints,
                                     sub, goal, ov))
        return out

    def _compose(self, cam: dict, rgb: np.ndarray, depth: np.ndarray | None, T_world_optical: np.ndarray | None,
                 keypoints: np.ndarray | None, sub: dict | None, goal: dict | None, ov: Overlays) -> CameraFrame:
        import cv2

        h, w = rgb.shape[:2]
        scale = max(ov.display_width_px / w, 1.0)
        W, H = round(w * scale), round(h * scale)
        img = cv2.resize(rgb, (W, H), interpolation=cv2.INTER_NEAREST)
        K = scale_intrinsics(np.asarray(cam["K"], dtype=np.float64), W / w, H / h)
        notes = []
        if T_world_optical is None:
            notes.append("no pose for this camera at this step (no ee pose logged): overlays skipped")
        else:
            def px(points: np.ndarray) -> np.ndarray:
                uv, z = project_points(np.asarray(points, dtype=np.float64).reshape(-1, 3), K, T_world_optical)
                # behind the camera, or so near its plane that the pixel overflows OpenCV's int coordinates
                uv[(z <= 0) | ~np.all(np.abs(uv) < MAX_PIXEL, axis=1)] = np.nan
                return uv

            r = max(2, W // 80)
            if ov.heatmap and sub is not None:
                # The heatmap is smooth: compute it at <= HEATMAP_WIDTH_PX and upsample (10x cheaper at 640 px).
                hw = min(W, HEATMAP_WIDTH_PX)
                hh = max(1, round(H * hw / W))
                Kh = scale_intrinsics(np.asarray(cam["K"], dtype=np.float64), hw / w, hh / h)
                hm = goal_heatmaps(np.asarray(sub["keypoints_m"]), Kh, T_world_optical, hh, hw).min(axis=0)
                hm = cv2.resize(hm, (W, H), interpolation=cv2.INTER_LINEAR)
                heat = (255 * (1 - hm)).astype(np.uint8)  # 255 at the goal points, falling off
                color = cv2.cvtColor(cv2.applyColorMap(heat, cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)
                img = cv2.addWeighted(img, 0.5, color, 0.5, 0)
            if ov.subgoal and sub is not None:
                _skeleton(img, px(sub["keypoints_m"]), SUBGOAL_RGB, r, filled=False)
            if ov.gmm and goal is not None:
                weights = np.asarray(goal["weights"], dtype=np.float64)
                for wgt, mean in zip(weights, goal["means_m"], strict=True):
                    c = px(np.asarray(mean)[3:4])[0]  # component by its grasp centre, size by weight
                    if np.all(np.isfinite(c)):
                        cv2.circle(img, _pt(c), max(2, int(3 * r * wgt / max(weights.max(), 1e-9))), COMPONENT_RGB, 1)
                _skeleton(img, px(goal["sampled_m"]), SAMPLED_RGB, r, filled=True)
                if goal["target_m"] is not None:
                    _skeleton(img, px(goal["target_m"]), TRUE_RGB, r, filled=False)
            if ov.keypoints and keypoints is not None:
                for c, color in zip(px(keypoints), KEYPOINT_RGB, strict=True):
                    if np.all(np.isfinite(c)):
                        cv2.circle(img, _pt(c), r, color, -1)
        depth_rgb, rng = None, None
        if depth is not None:
            sub_px = depth[::4, ::4]  # the colour range from every 16th pixel: the same range, 16x cheaper
            valid = sub_px[sub_px > 0]
            lo, hi = (int(np.percentile(valid, 2)), int(np.percentile(valid, 98))) if valid.size else (0, 1)
            hi = max(hi, lo + 1)
            norm = np.clip((depth.astype(np.float32) - lo) / (hi - lo), 0, 1)
            d8 = cv2.resize((255 * norm).astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST)
            depth_rgb = cv2.cvtColor(cv2.applyColorMap(d8, cv2.COLORMAP_TURBO), cv2.COLOR_BGR2RGB)
            depth_rgb[cv2.resize((depth == 0).astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST) > 0] = 0
            rng = (lo, hi)
        return CameraFrame(cam["camera"], img, depth_rgb, rng, notes)

    def close(self) -> None:
        with self._lock:
            if self._reader is not None:
                self._reader.close()
                self._reader = None


def sidecar_annotations(episode: Path | str) -> list[tuple[int, str]] | None:
    """(step, label) of the episode's annotation sidecar, or None without one (for the .rrd export)."""
    side = annotations_path(storage.location(episode))
    return [(a.step, a.label) for a in read_annotations(side).annotations] if sidecar_exists(side) else None


def _pt(uv: np.ndarray) -> tuple[int, int]:
    return int(round(float(uv[0]))), int(round(float(uv[1])))


def _skeleton(img: np.ndarray, uv: np.ndarray, color: tuple[int, int, int], r: int, *, filled: bool) -> None:
    """Base -> both fingertips as lines, the 4 keypoints as circles (filled or rings)."""
    import cv2

    ok = np.all(np.isfinite(uv), axis=1)
    for a, b in ((0, 1), (0, 2)):
        if ok[a] and ok[b]:
            cv2.line(img, _pt(uv[a]), _pt(uv[b]), color, 1)
    for i in np.flatnonzero(ok):
        cv2.circle(img, _pt(uv[i]), r, color, -1 if filled else 1)
