"""Frame cache: each episode's frames decoded and resized once, stored as memory-mapped ``.npy``.

Layout: ``<workspace>/cache/frames/<sha256[:24]>/<H>x<W>/`` with ``<cam>_rgb.npy`` (T, H, W, 3)
uint8, ``<cam>_depth.npy`` (T, H, W) uint16 (cameras with depth), ``<cam>_pose.npy`` (T, 4, 4)
world poses (cameras on the gripper move), ``calib.json`` and ``small.npz`` (keypoints, gripper,
actions, and the expert's ``/action/expert`` labels when the episode has them), and ``done.json``
written last. The key is the episode's content hash, so a changed file
gets a new entry and never reads a stale one; the size is in the path, so a changed resize too.
An entry is built in a temporary folder and renamed into place, so a crash or a concurrent
builder (another DDP rank) never leaves a half-written entry that looks complete.

Under ``torchrun`` the ranks of a machine share the decoding (:class:`CacheShard`): each builds
the entries of its own share of a dataset's episodes, then all wait at one barrier and open every
entry (memory maps: a rank reads only the frames its samples touch). The episode may be a URL
(``s3://...``, read through ``ghost_logs.storage``); the cache is always a local folder.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ghost_logs.errors import TrainingError
from ghost_logs.storage import Location
from training.preprocess import CameraCalib, calib_at_size, resize_depth, resize_rgb

CACHE_VERSION = 2  # 2: small.npz holds /action/expert as expert_action


@dataclass
class CachedEpisode:
    """Memory-mapped frames of one episode at one size, and its small per-step arrays."""

    root: Path
    rgb: dict[str, np.ndarray]        # cam -> (T, H, W, 3) uint8 memmap
    depth_mm: dict[str, np.ndarray]   # cam -> (T, H, W) uint16 memmap
    poses: dict[str, np.ndarray]      # cam -> (T, 4, 4) float64 world pose of the optical frame
    K: dict[str, np.ndarray]          # cam -> (3, 3) intrinsics at the cached size
    has_depth: dict[str, bool]
    keypoints: np.ndarray             # (T, 4, 3) m
    gripper_opening_m: np.ndarray     # (T,)
    action: np.ndarray | None         # (T, 10) executed, or None (human episodes)
    expert_action: np.ndarray | None = None  # (T, 10) /action/expert, NaN where absent; None without it

    @property
    def num_steps(self) -> int:
        return len(self.keypoints)

    @property
    def label(self) -> np.ndarray | None:
        """(T, 10) the action a policy learns at each step: the expert's (``/action/expert``) where
        the episode has it, else the executed one — the observations stay what was executed."""
        if self.expert_action is None or self.action is None:
            return self.action if self.expert_action is None else self.expert_action
        return np.where(np.isfinite(self.expert_action), self.expert_action, self.action)

    def calib(self, cam: str, t: int) -> CameraCalib:
        return CameraCalib(self.K[cam], self.poses[cam][t], self.has_depth[cam])


def entry_dir(cache_root: Path, sha256: str, hw: tuple[int, int]) -> Path:
    return cache_root / sha256[:24] / f"{hw[0]}x{hw[1]}"


def open_entry(d: Path, cams: tuple[str, ...]) -> CachedEpisode | None:
    """The cached entry, or None when it is absent, unfinished or lacks a camera."""
    done = d / "done.json"
    if not done.is_file():
        return None
    try:
        meta = json.loads(done.read_text())
    except (OSError, ValueError):
        return None
    if meta.get("version") != CACHE_VERSION or not set(cams) <= set(meta["cameras"]):
        return None
    calib = json.loads((d / "calib.json").read_text())
    small = np.load(d / "small.npz")
    rgb = {c: np.load(d / f"{c}_rgb.npy", mmap_mode="r") for c in cams}
    depth = {c: np.load(d / f"{c}_depth.npy", mmap_mode="r") for c in cams if calib[c]["has_depth"]}
    poses = {c: np.load(d / f"{c}_pose.npy") for c in cams}
    return CachedEpisode(
        d, rgb, depth, poses, {c: np.asarray(calib[c]["K"]) for c in cams}, {c: bool(calib[c]["has_depth"]) for c in cams},
        small["keypoints"], small["gripper_opening_m"], small["action"] if "action" in small.files else None,
        small["expert_action"] if "expert_action" in small.files else None,
    )


def build_entry(episode_path: Location, d: Path, hw: tuple[int, int]) -> None:
    """Decode every frame of the episode once, resize, and write the entry (atomic rename)."""
    from ghost_logs.log.reader import EpisodeReader

    tmp = d.parent / f".tmp-{d.name}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    tmp.mkdir(parents=True)
    try:
        with EpisodeReader(episode_path) as r:
            n = r.num_steps
            cams = sorted(c for c, spec in r.cameras.items())
            rgb = {c: np.lib.format.open_memmap(tmp / f"{c}_rgb.npy", "w+", np.uint8, (n, hw[0], hw[1], 3)) for c in cams}
            depth = {c: np.lib.format.open_memmap(tmp / f"{c}_depth.npy", "w+", np.uint16, (n, hw[0], hw[1]))
                     for c in cams if r.cameras[c].has_depth}
            poses = {c: np.tile(np.eye(4), (n, 1, 1)) for c in cams}
            seen = np.zeros(n, dtype=bool)
            for step in r.iter_steps():
                k = step.index
                seen[k] = True
                for c in cams:
                    if c not in step.color:
                        raise TrainingError(f"{episode_path}: step {k} has no image of camera {c!r}")
                    rgb[c][k] = resize_rgb(step.color[c], hw)
                    if c in depth:
                        depth[c][k] = resize_depth(step.depth_mm[c], hw)
                    if c in step.camera_poses:
                        poses[c][k] = step.camera_poses[c]
            if not seen.all():
                raise TrainingError(f"{episode_path}: steps {np.flatnonzero(~seen)[:5].tolist()} are missing; check the file")
            traj = r.trajectory()
            calib = {}
            for c in cams:
                spec = r.cameras[c]
                cc = calib_at_size(spec.K, spec.width, spec.height, np.eye(4), hw, spec.has_depth)
                calib[c] = {"K": cc.K.tolist(), "has_depth": spec.has_depth, "fixed": spec.fixed}
        for arr in (*rgb.values(), *depth.values()):
            arr.flush()
        del rgb, depth
        for c, p in poses.items():
            np.save(tmp / f"{c}_pose.npy", p)
        (tmp / "calib.json").write_text(json.dumps(calib))
        small = {"keypoints": traj["keypoints"], "gripper_opening_m": traj["gripper_opening_m"]}
        for key in ("action", "expert_action"):
            if traj[key] is not None:
                small[key] = traj[key]
        np.savez(tmp / "small.npz", **small)
        (tmp / "done.json").write_text(json.dumps({"version": CACHE_VERSION, "cameras": cams, "source": str(episode_path)}))
        try:
            os.rename(tmp, d)
        except OSError:
            if not (d / "done.json").is_file():  # someone else's complete entry won the race: fine
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def load_cached(cache_root: Path, episode_path: Location, sha256: str, hw: tuple[int, int], cams: tuple[str, ...]) -> CachedEpisode:
    """The episode's entry at size ``hw``, building it first when absent."""
    d = entry_dir(cache_root, sha256, hw)
    entry = open_entry(d, cams)
    if entry is None:
        if d.exists():  # unfinished or of another cache version: rebuild
            shutil.rmtree(d, ignore_errors=True)
        d.parent.mkdir(parents=True, exist_ok=True)
        build_entry(episode_path, d, hw)
        entry = open_entry(d, cams)
        if entry is None:
            raise TrainingError(f"{episode_path}: has no camera among {list(cams)} to cache; check the policy's cameras")
    return entry


@dataclass(frozen=True)
class CacheShard:
    """Which episodes this process decodes into the cache: positions ``rank, rank + world, ...``
    of a dataset's episode list. ``rank`` / ``world`` are the machine-local rank and rank count
    (torchrun's ``LOCAL_RANK`` / ``LOCAL_WORLD_SIZE``): the cache is a local folder, so every
    machine fills its own, its ranks sharing the work. ``world`` > 1 needs torch.distributed."""

    rank: int = 0
    world: int = 1

    def __post_init__(self) -> None:
        if not 0 <= self.rank < self.world:
            raise TrainingError(f"frame-cache shard: rank {self.rank} is not in 0..{self.world - 1}")

    @classmethod
    def from_env(cls) -> CacheShard:
        """This process's shard under torchrun (rank 0 of 1 without it)."""
        return cls(int(os.environ.get("LOCAL_RANK", 0)), int(os.environ.get("LOCAL_WORLD_SIZE", 1)))

    def positions(self, n: int) -> range:
        """Positions among ``n`` episodes that this rank decodes."""
        return range(self.rank, n, self.world)

    def wait(self) -> None:
        """Every rank's share is built (a barrier over all ranks; nothing without torchrun)."""
        if self.world > 1:
            import torch.distributed as dist

            dist.barrier()


def fill_cache(cache_root: Path, episodes: list[tuple[Location, str]], hw: tuple[int, int], cams: tuple[str, ...],
               shard: CacheShard = CacheShard(), progress: bool = False) -> dict[int, CachedEpisode]:
    """Build the missing entries of this rank's share of ``episodes`` ((path or URL, sha256) each);
    returns them opened, by position."""
    from tqdm import tqdm

    return {i: load_cached(cache_root, episodes[i][0], episodes[i][1], hw, cams)
            for i in tqdm(shard.positions(len(episodes)), desc="frame cache", disable=not progress, leave=False)}
