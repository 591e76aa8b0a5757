"""π_lo configuration: a Diffusion Policy conditioned on goal end-effector heatmaps.

CPU preset (the default): 48x64 px heatmaps read by a soft arg-min (``heatmap_mode="argmin"``:
each channel's goal pixel and minimum, no conv net) and the proprioception, no RGB encoder
(``use_rgb=True`` adds one small conv encoder shared by every camera), U-Net (64, 128, 256),
clean-sample prediction, lr 1e-3. ``paper()``: one
ResNet-18 (GroupNorm) per image key, the heatmaps of each camera their own key, U-Net
(512, 1024, 2048), EMA, the appendix's optimiser and warm-up.
"""

from __future__ import annotations

from dataclasses import dataclass

from ghost_logs.errors import TrainingError
from training.policies.diffusion.config import DiffusionConfig


@dataclass
class LoConfig(DiffusionConfig):
    heatmap_mode: str = "argmin"
    # CPU preset: no RGB encoder. Measured (docs/training.md): with RGB the held-out chunk error was
    # 2.65 vs 2.76 cm after 500 steps, at twice the cost per step; the goal the heatmaps show and
    # the proprioception carry what the motion needs. The paper preset sees RGB.
    use_rgb: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.heatmap_mode == "none":
            raise TrainingError("LoConfig needs goal heatmaps: heatmap_mode 'argmin', 'channels' or 'keys', not 'none'")

    @classmethod
    def cpu(cls) -> LoConfig:
        return cls()

    @classmethod
    def paper(cls) -> LoConfig:
        return cls(**paper_overrides(), heatmap_mode="keys", use_rgb=True)


def paper_overrides() -> dict:
    """Table 'Low-level policy hyperparameters' of the paper's appendix (shared with DP)."""
    return {
        "image_size": (120, 160),  # the sim's native resolution; the paper crops 700 px of real images
        "crop_frac": 0.95,  # the paper's crop jitter (30 px on 700)
        "encoder": "resnet18",
        "share_encoder": False,
        "feature_dim": 64,
        "num_kp": 32,
        "down_dims": (512, 1024, 2048),
        "batch_size": 4,
        "warmup_steps": 500,
        "use_ema": True,
        "prediction_type": "epsilon",
        "lr": 1e-4,
    }
