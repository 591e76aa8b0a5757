"""π_hi configuration: one dataclass, CPU-sized defaults that train in minutes, a ``paper()`` preset."""

from __future__ import annotations

from dataclasses import dataclass, field

from ghost_logs.errors import TrainingError
from training.augment import GripperNoiseConfig, ImageAugConfig
from training.configbase import ConfigBase
from training.preprocess import PreprocessConfig

BACKBONES = ("vit", "dinov2")


@dataclass(frozen=True)
class HiConfig(ConfigBase):
    """Dense per-patch GMM sub-goal transformer.

    CPU default (measured in docs/training.md): 48x64 inputs, 8 px patches -> 6x8 = 48 tokens a
    camera, 2 cameras; a conv stem of width 32, d_model 64, 2 layers, batch 16. ``paper()``: frozen DINOv2/v3 features from a local
    folder at 224x224 (16x16 patches), d_model 512, 4 layers, 8 heads, dropout 0.1, batch 128.
    """

    pre: PreprocessConfig = field(default_factory=lambda: PreprocessConfig(image_hw=(48, 64), patch_px=8))
    backbone: str = "vit"                  # vit (small, trained from scratch) | dinov2 (frozen, local folder)
    backbone_path: str = ""                # local transformers folder for dinov2/dinov3
    vit_width: int = 32                    # conv-stem / ViT width of the scratch backbone
    vit_layers: int = 0                    # per-camera transformer blocks of the scratch backbone
    d_model: int = 64
    layers: int = 2
    heads: int = 4
    ff_mult: int = 2
    dropout: float = 0.0
    pos_dim: int = 128                     # MLP(3 -> 128 -> 128) of the patch centre
    registers: int = 4
    num_embodiments: int = 2
    instruction_dim: int = 384
    instruction_film: bool = False         # FiLM the patch features by the instruction
    # Training rows: the episode's first start_steps steps repeated start_repeat times
    # (training.data.HiDataConfig says why). Off (0, 1) for checkpoints made before it; the cpu
    # preset turns it on (docs/training.md, "Grounding").
    start_steps: int = 0
    start_repeat: int = 1
    variances: tuple[float, ...] = (0.01, 0.05, 0.1, 0.25, 0.5)   # sigma^2, m^2
    uniform_weight: float = 0.1
    log_weight_floor: float = -10.0
    residual_scale_m: float = 0.1          # head output unit for the residuals (keeps init residuals small)
    # token dropout: none 60 %, U(0, max) fraction of patch tokens 30 %, a whole camera 10 %
    token_drop_p: tuple[float, float, float] = (0.6, 0.3, 0.1)
    token_drop_max_frac: float = 0.3
    image_aug: ImageAugConfig = field(default_factory=ImageAugConfig)
    gripper_noise: GripperNoiseConfig = field(default_factory=GripperNoiseConfig)
    # optimisation (the run's length, evaluation and seeds live in training.trainer.TrainConfig)
    batch_size: int = 16
    lr: float = 1e-3
    weight_decay: float = 1e-4
    betas: tuple[float, float] = (0.95, 0.999)
    warmup_steps: int = 100
    lr_schedule: str = "cosine"

    def __post_init__(self) -> None:
        if self.backbone not in BACKBONES:
            raise TrainingError(f"π_hi backbone {self.backbone!r} is not one of {', '.join(BACKBONES)}")
        if self.backbone == "dinov2" and not self.backbone_path:
            raise TrainingError("π_hi backbone 'dinov2' needs backbone_path, a local transformers folder (no download)")
        if self.d_model % self.heads:
            raise TrainingError(f"π_hi d_model {self.d_model} must be divisible by heads {self.heads}")
        if min(self.variances, default=0) <= 0:
            raise TrainingError(f"π_hi variances must be positive, got {self.variances}")
        if abs(sum(self.token_drop_p) - 1) > 1e-6 or min(self.token_drop_p) < 0:
            raise TrainingError(f"π_hi token_drop_p must be 3 probabilities summing to 1, got {self.token_drop_p}")
        if self.start_steps < 0 or self.start_repeat < 1:
            raise TrainingError(f"π_hi start_steps must be >= 0 and start_repeat >= 1, got "
                                f"{self.start_steps}, {self.start_repeat}")
        for name in ("batch_size", "layers"):
            if getattr(self, name) <= 0:
                raise TrainingError(f"π_hi {name} must be > 0, got {getattr(self, name)}")
        if not 0 <= self.dropout < 1:
            raise TrainingError(f"π_hi dropout must be in [0, 1), got {self.dropout}")

    @classmethod
    def paper(cls, backbone_path: str = "") -> HiConfig:
        return cls(
            pre=PreprocessConfig(image_hw=(224, 224), patch_px=16), backbone="dinov2" if backbone_path else "vit",
            backbone_path=backbone_path, vit_width=384, vit_layers=4, d_model=512, layers=4, heads=8, dropout=0.1,
            batch_size=128, lr=1e-4, weight_decay=1e-4, warmup_steps=100,
        )

    @classmethod
    def cpu(cls) -> HiConfig:
        return cls(start_steps=8, start_repeat=20)
