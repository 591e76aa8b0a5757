"""``HeatmapArgmin`` reads a goal heatmap back into its keypoint's pixel: checked against the pixel
``ghost_logs.geometry.project_points`` gives in float64, in view and outside the image."""

from __future__ import annotations

import numpy as np
import torch

from ghost_logs import geometry as geo
from training.nn.vision import HeatmapArgmin


def _pinhole(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    K = geo.intrinsics_from_fovy(60.0, w, h)
    T = np.eye(4)  # camera at the origin looking down +z
    return K, T


def test_soft_argmin_lands_on_the_projected_keypoint_pixel():
    h, w = 48, 64
    K, T = _pinhole(h, w)
    rng = np.random.default_rng(3)
    # Three keypoints per goal, in front of the camera and inside its view.
    pts = np.column_stack([rng.uniform(-0.15, 0.15, 30), rng.uniform(-0.1, 0.1, 30), rng.uniform(0.5, 0.9, 30)])
    uv, _ = geo.project_points(pts, K, T)  # (30, 2) float64 pixels
    assert ((uv >= 0) & (uv <= [w - 1, h - 1])).all()
    hm = np.stack([geo.goal_heatmaps(np.vstack([p, p, p, p]), K, T, h, w) for p in pts])  # (30, 3, H, W)
    reader = HeatmapArgmin(3)
    out = reader(torch.from_numpy(hm)).detach().numpy().reshape(30, 3, 3)
    px = (out[..., 0] + 1) / 2 * (w - 1)
    py = (out[..., 1] + 1) / 2 * (h - 1)
    # The soft arg-min is a weighted mean around the minimum: within half a pixel of the projection.
    assert np.abs(px - uv[:, None, 0]).max() < 0.5, np.abs(px - uv[:, None, 0]).max()
    assert np.abs(py - uv[:, None, 1]).max() < 0.5
    assert np.abs(out[..., 2]).max() < 0.1  # minimum ~0: the keypoint is in view


def test_a_keypoint_outside_the_image_reads_as_its_nearest_border_and_distance():
    h, w = 48, 64
    uv = np.array([[w + 20.0, 10.0], [10.0, -15.0]])
    hm = geo.ee_heatmaps(uv, h, w)[None]  # (1, 2, H, W)
    out = HeatmapArgmin(2)(torch.from_numpy(hm)).detach().numpy().reshape(2, 3)
    diag = np.hypot(h, w)
    # Off the image the heatmap is flatter, so the soft arg-min sits a few pixels inside the border.
    assert out[0, 0] > 0.85 and abs((out[0, 1] + 1) / 2 * (h - 1) - 10) < 3.0  # right border, row ~10
    assert out[1, 1] < -0.85 and abs((out[1, 0] + 1) / 2 * (w - 1) - 10) < 3.0  # top border, column ~10
    # The minimum tells how far outside: sqrt(distance to the nearest pixel / diagonal).
    np.testing.assert_allclose(out[:, 2], np.sqrt(np.array([21.0, 15.0]) / diag), atol=1e-5)


def test_gradients_flow_to_the_heatmaps_and_the_sharpness():
    hm = torch.rand(2, 3, 8, 8, requires_grad=True)
    reader = HeatmapArgmin(3)
    reader(hm).sum().backward()
    assert hm.grad is not None and hm.grad.abs().sum() > 0
    assert reader.log_beta.grad is not None and reader.log_beta.grad.abs().sum() > 0
