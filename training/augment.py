"""Augmentations of the paper's appendix, one sample at a time, from an explicit generator.

Images: crop-resize (the intrinsics follow the crop, so unprojection and heatmaps stay exact),
colour jitter, grayscale, Gaussian blur. Gripper token: uniform noise on position, rotation and
opening. Token dropout lives in the π_hi model (it masks attention).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ghost_logs import geometry as geo
from ghost_logs.errors import TrainingError
from training.configbase import ConfigBase
from training.preprocess import CameraCalib


@dataclass(frozen=True)
class ImageAugConfig(ConfigBase):
    crop_p: float = 0.3
    crop_scale: tuple[float, float] = (192 / 224, 1.0)  # side of the crop / side of the image (paper: 192..224 of 224)
    jitter_p: float = 0.3
    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.3
    grayscale_p: float = 0.1
    blur_p: float = 0.1
    blur_sigma: tuple[float, float] = (0.1, 1.5)

    def __post_init__(self) -> None:
        for name in ("crop_p", "jitter_p", "grayscale_p", "blur_p"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise TrainingError(f"augmentation {name} must be a probability in [0, 1], got {getattr(self, name)}")
        lo, hi = self.crop_scale
        if not 0.2 <= lo <= hi <= 1.0:
            raise TrainingError(f"augmentation crop_scale must satisfy 0.2 <= lo <= hi <= 1, got {self.crop_scale}")

    @classmethod
    def off(cls) -> ImageAugConfig:
        return cls(crop_p=0.0, jitter_p=0.0, grayscale_p=0.0, blur_p=0.0)


@dataclass(frozen=True)
class GripperNoiseConfig(ConfigBase):
    """Uniform noise on the gripper token with probability ``p`` (paper: 1 cm, 3 degrees, 0.5 cm)."""

    p: float = 0.4
    position_m: float = 0.01
    rotation_deg: float = 3.0
    opening_m: float = 0.005

    def __post_init__(self) -> None:
        if not 0.0 <= self.p <= 1.0:
            raise TrainingError(f"gripper noise p must be in [0, 1], got {self.p}")


def crop_resize(
    rgb: np.ndarray, depth_mm: np.ndarray | None, calib: CameraCalib, rng: np.random.Generator, scale: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray | None, CameraCalib]:
    """Random crop (same aspect) resized back to the input size; K follows (shift, then scale)."""
    h, w = rgb.shape[:2]
    s = rng.uniform(*scale)
    ch, cw = max(2, int(round(h * s))), max(2, int(round(w * s)))
    y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    rgb2 = cv2.resize(rgb[y0 : y0 + ch, x0 : x0 + cw], (w, h), interpolation=cv2.INTER_LINEAR)
    d2 = None
    if depth_mm is not None:
        d2 = cv2.resize(np.ascontiguousarray(depth_mm[y0 : y0 + ch, x0 : x0 + cw]), (w, h), interpolation=cv2.INTER_NEAREST)
    K = np.array(calib.K, dtype=np.float64)
    K[0, 2] -= x0
    K[1, 2] -= y0
    return rgb2, d2, CameraCalib(geo.scale_intrinsics(K, w / cw, h / ch), calib.T_world_optical, calib.has_depth)


@dataclass(frozen=True)
class Photometric:
    """One image's drawn photometric changes: jitter factors (brightness, contrast, saturation) or
    None, grayscale or not, blur sigma or None."""

    jitter: tuple[float, float, float] | None
    grayscale: bool
    blur_sigma: float | None


def draw_photometric(rng: np.random.Generator, cfg: ImageAugConfig) -> Photometric:
    """The random draws of :func:`photometric`, in its order; they do not depend on the image, so a
    dataset that does not build an image still draws them and keeps every later draw where it was."""
    jitter = None
    if rng.random() < cfg.jitter_p:
        b = rng.uniform(1 - cfg.brightness, 1 + cfg.brightness)
        c = rng.uniform(1 - cfg.contrast, 1 + cfg.contrast)
        jitter = (float(b), float(c), float(rng.uniform(1 - cfg.saturation, 1 + cfg.saturation)))
    gray = bool(rng.random() < cfg.grayscale_p)
    sigma = float(rng.uniform(*cfg.blur_sigma)) if rng.random() < cfg.blur_p else None
    return Photometric(jitter, gray, sigma)


def apply_photometric(rgb: np.ndarray, p: Photometric) -> np.ndarray:
    """Drawn colour jitter, grayscale and blur on (H, W, 3) uint8 -> (H, W, 3) uint8 (the image
    itself when nothing was drawn: the float round trip would give the same bytes)."""
    if p.jitter is None and not p.grayscale and p.blur_sigma is None:
        return rgb
    img = rgb.astype(np.float32)
    if p.jitter is not None:
        img = img * p.jitter[0]
        mean = img.mean()
        img = (img - mean) * p.jitter[1] + mean
        gray = img @ np.array([0.299, 0.587, 0.114], np.float32)
        img = (img - gray[..., None]) * p.jitter[2] + gray[..., None]
    if p.grayscale:
        img = np.repeat((img @ np.array([0.299, 0.587, 0.114], np.float32))[..., None], 3, axis=-1)
    if p.blur_sigma is not None:
        img = cv2.GaussianBlur(img, (0, 0), p.blur_sigma)
    return np.clip(img, 0, 255).astype(np.uint8)


def photometric(rgb: np.ndarray, rng: np.random.Generator, cfg: ImageAugConfig) -> np.ndarray:
    """Colour jitter, grayscale and blur on (H, W, 3) uint8 -> (H, W, 3) uint8."""
    return apply_photometric(rgb, draw_photometric(rng, cfg))


def noisy_gripper(state: np.ndarray, rng: np.random.Generator, cfg: GripperNoiseConfig) -> np.ndarray:
    """Gripper token (10,) = position, 6D rotation, opening -> the same with uniform noise (prob. ``p``)."""
    if rng.random() >= cfg.p:
        return state
    out = np.array(state, dtype=np.float64)
    out[:3] += rng.uniform(-cfg.position_m, cfg.position_m, 3)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.deg2rad(rng.uniform(-cfg.rotation_deg, cfg.rotation_deg))
    dR, _ = cv2.Rodrigues(axis * angle)
    out[3:9] = geo.rotation_6d_from_matrix(dR @ geo.matrix_from_rotation_6d(out[3:9]))
    out[9] = max(0.0, out[9] + rng.uniform(-cfg.opening_m, cfg.opening_m))
    return out.astype(np.float32)
