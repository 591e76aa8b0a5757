"""Datasets from split manifests: π_hi samples (observation at t -> next sub-goal) and π_lo / DP
samples (observation horizon 2, action chunk 16, heatmaps of the current sub-goal).

Episodes come from a split only (:func:`split_episodes` refuses a missing or changed one); their
sub-goals from the catalog (gripper sub-goals for robot episodes, annotations for human ones);
frames from the frame cache. A dataset key is ``(sample index, augmentation seed)`` so every
random choice is a function of the key: runs resume exactly and DDP ranks agree.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from ghost_logs import geometry as geo
from ghost_logs.errors import TrainingError
from ghost_logs.workspace import Workspace
from training.augment import (
    GripperNoiseConfig,
    ImageAugConfig,
    apply_photometric,
    crop_resize,
    draw_photometric,
    noisy_gripper,
    photometric,
)
from training.configbase import ConfigBase
from training.frame_cache import CachedEpisode, CacheShard, fill_cache, load_cached
from training.preprocess import (
    Frames,
    PreprocessConfig,
    embodiment_id,
    gripper_state,
    heatmaps_many,
    hi_inputs,
    rgb_chw,
)
from training.registry import DataRequest
from training.text import InstructionCache


@dataclass
class EpisodeEntry:
    episode_id: str
    path: Path | str                # a local path, or the URL of an episode on object storage
    sha256: str
    task: str
    embodiment: str
    kind: str
    instruction: str
    part: str                       # train | val
    num_steps: int
    subgoal_steps: np.ndarray       # (S,) int, increasing
    subgoal_keypoints: np.ndarray   # (S, 4, 3) m
    subgoal_labels: list[str] = field(default_factory=list)
    cameras: tuple[str, ...] = ()   # the cameras the file records (the catalog's episodes.cameras)

    @property
    def is_robot(self) -> bool:
        return embodiment_id(self.embodiment, self.kind) == 0

    def next_subgoal(self, t: int) -> int | None:
        """Index of the first sub-goal strictly after step ``t`` (None after the last)."""
        i = int(np.searchsorted(self.subgoal_steps, t, side="right"))
        return i if i < len(self.subgoal_steps) else None


def require_cameras(split_name: str, episodes: list[EpisodeEntry], cameras: tuple[str, ...],
                    set_arg: Callable[[list[str]], str]) -> None:
    """Refuse, before any frame is cached, a split with an episode that lacks a camera the config
    reads; ``set_arg(cameras every episode has)`` -> the ``--set`` that would train on those."""
    bad = [e for e in episodes if not set(cameras) <= set(e.cameras)]
    if not bad:
        return
    common = sorted(set.intersection(*(set(e.cameras) for e in episodes)))
    fix = f"train on the cameras every episode has: {set_arg(common)}" if common else "leave those episodes out of the split"
    shown = "; ".join(f"{str(e.path).rsplit('/', 1)[-1]} has {list(e.cameras)}" for e in bad[:3]) + (" ..." if len(bad) > 3 else "")
    raise TrainingError(f"split {split_name!r}: {len(bad)} episode(s) lack a camera of {list(cameras)} ({shown}); {fix}")


def split_episodes(workspace: Path | str, split_name: str) -> tuple[object, list[EpisodeEntry]]:
    """The split (checked unchanged) and its episodes with sub-goals; a clear error otherwise."""
    from ghost_logs.catalog.catalog import Catalog
    from ghost_logs.catalog.splits import require_split

    ws = Workspace.of(workspace)
    split = require_split(ws, split_name)
    ids = [e["episode_id"] for e in split.episodes]
    with Catalog(ws) as cat:
        eps = cat.episodes("episode_id IN (SELECT unnest($ids))", {"ids": ids},
                           columns=["episode_id", "instruction", "annotations_sha256", "sha256", "cameras"])
        sgs = cat.subgoals("episode_id IN (SELECT unnest($ids))", {"ids": ids})
    info = {r["episode_id"]: r for r in eps.to_dicts()}
    by_ep: dict[str, list[dict]] = {}
    for r in sgs.to_dicts():
        by_ep.setdefault(r["episode_id"], []).append(r)
    out = []
    for e in split.episodes:
        row = info.get(e["episode_id"])
        if row is None or row["sha256"] != e["sha256"] or row["annotations_sha256"] != e.get("annotations_sha256"):
            raise TrainingError(f"split {split_name!r}: episode {e['path']} is not in the catalog as frozen; run `ghost index -w {ws.name}`")
        human = embodiment_id(e["embodiment"], e["kind"]) == 1
        rows = [r for r in by_ep.get(e["episode_id"], []) if r["source"] == ("annotation" if human else "gripper")]
        rows.sort(key=lambda r: r["step"])
        out.append(EpisodeEntry(
            e["episode_id"], ws.resolve(e["path"]), e["sha256"], e["task"], e["embodiment"], e["kind"],
            row["instruction"] or "", e["split"], int(e["num_steps"]),
            np.array([r["step"] for r in rows], dtype=np.int64),
            np.array([r["keypoints_m"] for r in rows], dtype=np.float64).reshape(-1, 4, 3),
            [r["label"] for r in rows], tuple(row["cameras"] or ()),
        ))
    return split, out


def cache_root(workspace: Path | str) -> Path:
    return Workspace.of(workspace).frame_cache_dir


def _instruction_table(workspace: Path | str, texts: list[str]) -> np.ndarray:
    """(len(texts), 384) embeddings, from the workspace's instruction cache (encoding the new ones)."""
    return InstructionCache(Workspace.of(workspace).cache_dir).get(texts) if texts else np.zeros((0, 384), np.float32)


class _Base(torch.utils.data.Dataset):
    """``shard`` (local rank, local rank count): under torchrun the ranks of a machine decode their
    own share of the episodes and local rank 0 the instruction embeddings, then each opens all."""

    def __init__(self, episodes: list[EpisodeEntry], pre: PreprocessConfig, workspace: Path | str,
                 cams_needed: tuple[str, ...], progress: bool = True, shard: tuple[int, int] = (0, 1)) -> None:
        self.episodes = episodes
        self.pre = pre
        root, sh = cache_root(workspace), CacheShard(*shard)
        built = fill_cache(root, [(ep.path, ep.sha256) for ep in episodes], pre.image_hw, cams_needed, sh, progress)
        texts = sorted({ep.instruction for ep in episodes})
        table = _instruction_table(workspace, texts) if sh.rank == 0 else None
        sh.wait()
        self.cache: list[CachedEpisode] = [
            built[i] if i in built else load_cached(root, ep.path, ep.sha256, pre.image_hw, cams_needed)
            for i, ep in enumerate(episodes)]
        table = _instruction_table(workspace, texts) if table is None else table
        self.instruction_emb = {t: table[i] for i, t in enumerate(texts)}
        self.samples: np.ndarray = np.zeros((0, 2), dtype=np.int64)
        self._grip: dict[int, np.ndarray] = {}  # episode -> (T, 10) gripper tokens, filled on first use

    def __len__(self) -> int:
        return len(self.samples)

    @staticmethod
    def _key(key: int | tuple[int, int | None]) -> tuple[int, np.random.Generator | None]:
        if isinstance(key, tuple | list):
            i, seed = key
            return int(i), None if seed is None else np.random.default_rng(int(seed))
        return int(key), None


@dataclass(frozen=True)
class HiDataConfig(ConfigBase):
    stride: int = 1                         # use every stride-th step of each episode
    image_aug: ImageAugConfig = field(default_factory=ImageAugConfig)
    gripper_noise: GripperNoiseConfig = field(default_factory=GripperNoiseConfig)
    waypoints: int = 10                     # MimicPlay: future grasp-centre waypoints ...
    waypoint_every: int = 7                 # ... every this many steps
    # The first ``start_steps`` steps of every episode appear ``start_repeat`` times. Later the
    # gripper's own heading tells which object is meant; only at the start must π_hi read the
    # instruction, and trained on all steps alike it learns the heading and picks the named object
    # at chance on unseen layouts (docs/training.md, "Grounding").
    start_steps: int = 0
    start_repeat: int = 1

    def __post_init__(self) -> None:
        if self.stride < 1 or self.start_steps < 0 or self.start_repeat < 1:
            raise TrainingError(f"π_hi data: stride and start_repeat must be >= 1 and start_steps >= 0, "
                                f"got {self.stride}, {self.start_repeat}, {self.start_steps}")


class HiDataset(_Base):
    """π_hi samples. Item keys (numpy, collated to tensors):

    ``rgb`` (N, 3, H, W) float32 0..1; ``patch_xyz`` (N, P, 3) m world; ``patch_valid`` (N, P) bool;
    ``gripper`` (10,); ``instruction_emb`` (384,); ``embodiment`` () int64; ``target`` (4, 3) m;
    ``waypoints`` (10, 3) m future grasp centres; ``episode`` (), ``step`` (), ``subgoal_index`` ().
    """

    def __init__(self, episodes: list[EpisodeEntry], pre: PreprocessConfig, workspace: Path | str,
                 data: HiDataConfig = HiDataConfig(), progress: bool = True, shard: tuple[int, int] = (0, 1)) -> None:
        super().__init__(episodes, pre, workspace, pre.cameras, progress, shard)
        self.data = data
        for ep, c in zip(episodes, self.cache, strict=True):
            missing = [cam for cam in pre.depth_cameras if not c.has_depth[cam]]
            if missing:
                raise TrainingError(f"{ep.path}: camera {missing[0]!r} has no depth; π_hi unprojects patch centres "
                                    f"with depth (cameras {list(pre.depth_cameras)}); drop it from the config's cameras")
        rows = []
        for e, ep in enumerate(episodes):
            last = int(ep.subgoal_steps[-1]) if len(ep.subgoal_steps) else -1
            for t in range(0, min(last, ep.num_steps), data.stride):
                rows += [(e, t)] * (data.start_repeat if t < data.start_steps else 1)
        self.samples = np.array(rows, dtype=np.int64).reshape(-1, 2)

    def _gripper_tokens(self, e: int) -> np.ndarray:
        """(T, 10) gripper tokens of episode ``e``, computed on its first sample (a token's pose
        from keypoints was a fifth of a sample's time); lazily, so a large split opens at once."""
        if e not in self._grip:
            self._grip[e] = proprio(self.cache[e])
        return self._grip[e]

    def __getitem__(self, key: int | tuple[int, int | None]) -> dict[str, np.ndarray]:
        i, rng = self._key(key)
        e, t = (int(x) for x in self.samples[i])
        ep, c = self.episodes[e], self.cache[e]
        g = ep.next_subgoal(t)
        g = len(ep.subgoal_steps) - 1 if g is None else g  # (only MimicPlay's low level asks past the last)
        frames, calibs = Frames({}, {}), {}
        for cam in self.pre.cameras:
            img, depth, calib = np.asarray(c.rgb[cam][t]), np.asarray(c.depth_mm[cam][t]), c.calib(cam, t)
            if rng is not None:
                if rng.random() < self.data.image_aug.crop_p:
                    img, depth, calib = crop_resize(img, depth, calib, rng, self.data.image_aug.crop_scale)
                img = photometric(img, rng, self.data.image_aug)
            frames.rgb[cam], frames.depth_mm[cam], calibs[cam] = img, depth, calib
        grip = self._gripper_tokens(e)[t].copy()
        if rng is not None:
            grip = noisy_gripper(grip, rng, self.data.gripper_noise)
        n = c.num_steps
        future = [min(t + self.data.waypoint_every * (k + 1), n - 1) for k in range(self.data.waypoints)]
        sample = hi_inputs(self.pre, frames, calibs, grip, self.instruction_emb[ep.instruction],
                           embodiment_id(ep.embodiment, ep.kind))
        return {
            **sample,
            "target": ep.subgoal_keypoints[g].astype(np.float32),
            "waypoints": c.keypoints[future, 3].astype(np.float32),
            "episode": np.int64(e), "step": np.int64(t), "subgoal_index": np.int64(g),
        }


@dataclass(frozen=True)
class LoDataConfig(ConfigBase):
    obs_horizon: int = 2
    chunk: int = 16
    stride: int = 1
    image_aug: ImageAugConfig = field(default_factory=lambda: ImageAugConfig(crop_p=0.0, grayscale_p=0.0, blur_p=0.0))
    # the image keys to build: the ones the model reads (its Method's keys); the others are cheap
    images: tuple[str, ...] = ("rgb", "heatmaps")

    def __post_init__(self) -> None:
        unknown = set(self.images) - {"rgb", "heatmaps"}
        if unknown:
            raise TrainingError(f"LoDataConfig.images {sorted(unknown)}: the image keys are 'rgb' and 'heatmaps'")


class LoDataset(_Base):
    """π_lo / DP samples in the batch format of the policies (robot episodes only):

    ``rgb`` (To, N, 3, H, W); ``heatmaps`` (To, N, 3, H, W) of the current sub-goal (the next one
    after t) in each camera's pose at that frame; ``state`` (To, 10) proprio (ee position, 6D
    rotation, opening); ``instruction_emb`` (384,); ``action`` (16, 10); ``action_is_pad`` (16,).

    ``action`` is the label: ``/action/expert`` on the steps an episode has it, else ``/action``.
    """

    def __init__(self, episodes: list[EpisodeEntry], pre: PreprocessConfig, workspace: Path | str,
                 data: LoDataConfig = LoDataConfig(), progress: bool = True, hi_pre: PreprocessConfig | None = None,
                 shard: tuple[int, int] = (0, 1)) -> None:
        robot = [ep for ep in episodes if ep.is_robot]
        if not robot:
            raise TrainingError("the split has no robot episodes; π_lo and DP learn from robot actions — "
                                "make a split with kind = 'teleop' episodes")
        super().__init__(robot, pre, workspace, pre.cameras, progress, shard)
        self.data = data
        # The labels: the expert's /action/expert where an episode has it (DART noise, a relabelled
        # rollout), else the executed /action; the observations are always what was executed.
        self.labels = [c.label for c in self.cache]
        for ep, a in zip(robot, self.labels, strict=True):
            if a is None or not np.isfinite(a).all():
                raise TrainingError(f"{ep.path}: has no (or incomplete) /action; π_lo needs actions at every step")
        rows = [(e, t) for e, ep in enumerate(robot) for t in range(0, ep.num_steps - 1, data.stride)]
        self.samples = np.array(rows, dtype=np.int64).reshape(-1, 2)
        # (T, 10) proprio per episode, once: recomputing a whole episode's for every sample was
        # 80 % of a sample's loading time.
        self.proprio = [proprio(c).astype(np.float32) for c in self.cache]
        # MimicPlay's low level: the planner's π_hi-style inputs at t, keys prefixed "hi_"
        self.hi = HiDataset.__new__(HiDataset) if hi_pre is not None else None
        if self.hi is not None:
            _Base.__init__(self.hi, robot, hi_pre, workspace, hi_pre.cameras, progress, shard)
            self.hi.data = HiDataConfig()
            self.hi.samples = self.samples

    def stats(self) -> dict[str, dict[str, np.ndarray]]:
        """Min-max normalisation statistics of actions and proprio over the dataset's episodes."""
        acts = np.concatenate(self.labels)
        states = np.concatenate(self.proprio)
        return {"action": {"min": acts.min(0), "max": acts.max(0)}, "state": {"min": states.min(0), "max": states.max(0)}}

    def _images(self, c: CachedEpisode, obs_t: list[int], goal: np.ndarray, rng: np.random.Generator | None
                ) -> dict[str, np.ndarray]:
        return _lo_images(self, c, obs_t, goal, rng)

    def __getitem__(self, key: int | tuple[int, int | None]) -> dict[str, np.ndarray]:
        i, rng = self._key(key)
        e, t = (int(x) for x in self.samples[i])
        ep, c = self.episodes[e], self.cache[e]
        g = ep.next_subgoal(t)
        goal = ep.subgoal_keypoints[len(ep.subgoal_steps) - 1 if g is None else g]
        obs_t = [max(0, t - self.data.obs_horizon + 1 + k) for k in range(self.data.obs_horizon)]
        images = self._images(c, obs_t, goal, rng)
        n = c.num_steps
        idx = np.arange(t, t + self.data.chunk)
        pad = idx >= n
        act = self.labels[e][np.minimum(idx, n - 1)].astype(np.float32)
        extra = {}
        if self.hi is not None:
            h = self.hi[i]
            extra = {f"hi_{k}": h[k] for k in ("rgb", "patch_xyz", "patch_valid", "gripper", "instruction_emb", "embodiment")}
        if rng is not None:
            # The diffusion noise, step and crop of this sample (see DiffusionPolicy.forward): keyed
            # to the sample like the augmentations, so DDP ranks and resumed runs draw the same.
            extra["noise_seed"] = np.int64(rng.integers(0, 2**62))
        return {**extra, **images, "state": self.proprio[e][obs_t],
                "instruction_emb": self.instruction_emb[ep.instruction], "action": act, "action_is_pad": pad,
                "goal": goal.astype(np.float32), "episode": np.int64(e), "step": np.int64(t)}


def _lo_images(ds: LoDataset, c: CachedEpisode, obs_t: list[int], goal: np.ndarray, rng: np.random.Generator | None
               ) -> dict[str, np.ndarray]:
    """``rgb`` / ``heatmaps`` (To, N, 3, H, W) of the observation steps, only those in
    ``data.images``. The augmentation is drawn for every image either way, so the sample's later
    draws (its noise seed) do not depend on which images are built."""
    shape = (len(obs_t), len(ds.pre.cameras), 3, *ds.pre.image_hw)
    want = set(ds.data.images)
    rgb = np.empty(shape, np.float32) if "rgb" in want else None
    for a, s in enumerate(obs_t):
        for b, cam in enumerate(ds.pre.cameras):
            aug = draw_photometric(rng, ds.data.image_aug) if rng is not None else None
            if rgb is not None:
                img = np.asarray(c.rgb[cam][s])
                rgb_chw(img if aug is None else apply_photometric(img, aug), out=rgb[a, b])
    out = {"rgb": rgb} if rgb is not None else {}
    if "heatmaps" in want:
        out["heatmaps"] = _lo_heatmaps(ds, c, obs_t, goal)
    return out


def _lo_heatmaps(ds: LoDataset, c: CachedEpisode, obs_t: list[int], goal: np.ndarray) -> np.ndarray:
    """(To, N, 3, H, W) heatmaps of the goal in every camera at every observation step, rendered in
    one batch; when no camera moved between the steps (fixed cameras) each is rendered once."""
    cams = ds.pre.cameras
    moving = [not bool(np.array_equal(c.poses[cam][obs_t[0]], c.poses[cam][s])) for cam in cams for s in obs_t[1:]]
    if not any(moving):
        heat = heatmaps_many(goal, [c.calib(cam, obs_t[0]) for cam in cams], ds.pre.image_hw)
        return np.broadcast_to(heat, (len(obs_t), *heat.shape)).copy()
    heat = heatmaps_many(goal, [c.calib(cam, s) for s in obs_t for cam in cams], ds.pre.image_hw)
    return heat.reshape(len(obs_t), len(cams), *heat.shape[1:])


def proprio(c: CachedEpisode) -> np.ndarray:
    """(T, 10) proprio of a robot episode from its gripper keypoints: ee position, 6D rotation, opening."""
    return np.stack([gripper_state(kp) for kp in c.keypoints])


def collate(items: list[dict[str, np.ndarray]]) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.stack([it[k] for it in items])) for k in items[0]}


def rotation_error_deg(r6_a: np.ndarray, r6_b: np.ndarray) -> np.ndarray:
    """Angle (...,) in degrees between 6D rotations (..., 6) (ghost_logs.geometry's convention)."""
    Ra, Rb = geo.matrix_from_rotation_6d(r6_a), geo.matrix_from_rotation_6d(r6_b)
    cos = (np.trace(np.swapaxes(Ra, -1, -2) @ Rb, axis1=-2, axis2=-1) - 1) / 2
    return np.rad2deg(np.arccos(np.clip(cos, -1, 1)))


def hi_datasets(req: DataRequest, pre: PreprocessConfig, train: HiDataConfig, val: HiDataConfig
                ) -> tuple[HiDataset, HiDataset | None]:
    """π_hi-style datasets of a split: every training episode, and the val part (``req.val_stride``)."""
    val_eps = req.part("val")
    return (HiDataset(req.part("train"), pre, req.workspace, train, req.progress, req.shard),
            HiDataset(val_eps, pre, req.workspace, val, req.progress, req.shard) if val_eps else None)


def lo_datasets(req: DataRequest, pre: PreprocessConfig, obs_horizon: int, chunk: int,
                hi_pre: PreprocessConfig | None = None, keys: tuple[str, ...] = ("rgb", "heatmaps")
                ) -> tuple[LoDataset, LoDataset | None]:
    """π_lo / DP datasets of a split: the robot episodes of each part, building the image keys among
    ``keys`` (what the model reads) only (``hi_pre``: also the frozen planner's inputs, MimicPlay's low level)."""
    lo = LoDataConfig(obs_horizon=obs_horizon, chunk=chunk, images=tuple(k for k in ("rgb", "heatmaps") if k in keys))
    val_robot = [e for e in req.part("val") if e.is_robot]
    train = LoDataset(req.part("train"), pre, req.workspace, lo, req.progress, hi_pre=hi_pre, shard=req.shard)
    val = (LoDataset(val_robot, pre, req.workspace, replace(lo, stride=req.val_stride), req.progress, hi_pre=hi_pre,
                     shard=req.shard)
           if val_robot else None)
    return train, val
